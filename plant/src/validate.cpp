// Set-up validation helpers shared by the plant, link and command-buffer configs.
#include "validate.h"

#include <charconv>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <system_error>

namespace aemc::plant::detail {

std::string format_number(double value) {
  if (std::isnan(value)) return "nan";
  if (std::isinf(value)) return value > 0 ? "inf" : "-inf";
  char buf[64];
  const auto res = std::to_chars(buf, buf + sizeof(buf), value);
  if (res.ec != std::errc()) return "?";
  return std::string(buf, res.ptr);
}

std::string format_number(std::int64_t value) { return std::to_string(value); }

void fail(const std::string& field, const std::string& value, const std::string& what) {
  throw std::invalid_argument(field + " = " + value + " " + what);
}

namespace {
std::string range_text(double lo, double hi) {
  return "[" + format_number(lo) + ", " + format_number(hi) + "]";
}
}  // namespace

void require_finite(const std::string& field, double value) {
  if (!std::isfinite(value)) fail(field, format_number(value), "is not a finite number");
}

void require_range(const std::string& field, double value, double lo, double hi) {
  require_finite(field, value);
  if (!(value >= lo && value <= hi)) {
    fail(field, format_number(value), "is outside the allowed range " + range_text(lo, hi));
  }
}

void require_positive(const std::string& field, double value) {
  require_finite(field, value);
  if (!(value > 0.0)) fail(field, format_number(value), "is outside the allowed range (0, inf)");
}

void require_non_negative(const std::string& field, double value) {
  require_range(field, value, 0.0, std::numeric_limits<double>::infinity());
}

void require_probability(const std::string& field, double value) {
  require_range(field, value, 0.0, 1.0);
}

void require_range(const std::string& field, std::int64_t value, std::int64_t lo, std::int64_t hi) {
  if (value < lo || value > hi) {
    fail(field, format_number(value),
         "is outside the allowed range [" + format_number(lo) + ", " + format_number(hi) + "]");
  }
}

std::int64_t saturating_add(std::int64_t a, std::int64_t b) {
  std::int64_t r = 0;
  if (__builtin_add_overflow(a, b, &r)) {
    return b > 0 ? std::numeric_limits<std::int64_t>::max()
                 : std::numeric_limits<std::int64_t>::min();
  }
  return r;
}

std::int64_t saturating_mul(std::int64_t a, std::int64_t b) {
  std::int64_t r = 0;
  if (__builtin_mul_overflow(a, b, &r)) {
    return ((a < 0) != (b < 0)) ? std::numeric_limits<std::int64_t>::min()
                                : std::numeric_limits<std::int64_t>::max();
  }
  return r;
}

}  // namespace aemc::plant::detail
