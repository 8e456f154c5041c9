// The per-message codec paths: a measurement decoded into a reused Meas, a command encoded
// into a reused buffer, neither building a JSON DOM nor allocating once the buffers are warm.
//
// decode_meas(payload, limits, out, error) runs a small strict parser that accepts only what
// the DOM decoder (codec.cpp) accepts with the same value: plain keys from the allowed set,
// each once, numbers of JSON's grammar, nothing else. Anything it is not sure of (an escape in
// a key, a negative zero, a number that overflows, an unknown key, any error at all) goes to the
// DOM decoder, whose verdict and DecodeError are the reference. So the fast path decides only
// acceptances, and the rejection rules and texts stay exactly those of codec.cpp; the agreement
// is tested payload by payload in tests/proto/codec_fast_test.cpp.
#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdint>
#include <limits>
#include <nlohmann/json.hpp>
#include <system_error>

#include "aemc/proto/codec.h"

namespace aemc::proto {
namespace {

constexpr std::uint64_t kU64Max = std::numeric_limits<std::uint64_t>::max();
constexpr std::uint64_t kI64Max =
    static_cast<std::uint64_t>(std::numeric_limits<std::int64_t>::max());

// A cursor over the payload; every method returns false where the fast path gives up.
class Cursor {
 public:
  explicit Cursor(std::string_view s) : p_(s.data()), end_(s.data() + s.size()) {}

  void SkipSpace() {
    while (p_ < end_ && (*p_ == ' ' || *p_ == '\t' || *p_ == '\n' || *p_ == '\r')) ++p_;
  }
  bool Take(char c) {
    SkipSpace();
    if (p_ == end_ || *p_ != c) return false;
    ++p_;
    return true;
  }
  bool Peek(char c) {
    SkipSpace();
    return p_ < end_ && *p_ == c;
  }
  bool AtEnd() {
    SkipSpace();
    return p_ == end_;
  }

  // A key of printable ASCII without escapes (what every protocol key is).
  bool Key(std::string_view* key) {
    if (!Take('"')) return false;
    const char* start = p_;
    while (p_ < end_ && *p_ != '"') {
      const auto c = static_cast<unsigned char>(*p_);
      if (c < 0x20 || c >= 0x7f || c == '\\') return false;
      ++p_;
    }
    if (p_ == end_) return false;
    *key = std::string_view(start, static_cast<std::size_t>(p_ - start));
    ++p_;
    return Take(':');
  }

  // A number token of JSON's grammar: -?(0|[1-9][0-9]*)(.[0-9]+)?([eE][+-]?[0-9]+)?
  bool Number(std::string_view* token, bool* integer) {
    SkipSpace();
    const char* start = p_;
    if (p_ < end_ && *p_ == '-') ++p_;
    if (p_ == end_) return false;
    if (*p_ == '0') {
      ++p_;
    } else if (*p_ >= '1' && *p_ <= '9') {
      while (p_ < end_ && IsDigit(*p_)) ++p_;
    } else {
      return false;
    }
    *integer = true;
    if (p_ < end_ && *p_ == '.') {
      ++p_;
      if (!Digits()) return false;
      *integer = false;
    }
    if (p_ < end_ && (*p_ == 'e' || *p_ == 'E')) {
      ++p_;
      if (p_ < end_ && (*p_ == '+' || *p_ == '-')) ++p_;
      if (!Digits()) return false;
      *integer = false;
    }
    *token = std::string_view(start, static_cast<std::size_t>(p_ - start));
    return true;
  }

  // A non-negative JSON integer <= hi ("-0" and negatives are left to the DOM decoder).
  bool Unsigned(std::uint64_t hi, std::uint64_t* out) {
    std::string_view t;
    bool integer = false;
    if (!Number(&t, &integer) || !integer || t[0] == '-') return false;
    std::uint64_t v = 0;
    const auto r = std::from_chars(t.data(), t.data() + t.size(), v);
    if (r.ec != std::errc() || v > hi) return false;
    *out = v;
    return true;
  }

  // A number as the DOM decoder reads it: integers as nlohmann stores them (int64 or uint64)
  // converted to double, so "-0" is +0.0; other numbers correctly rounded, like strtod.
  bool Double(double* out) {
    std::string_view t;
    bool integer = false;
    if (!Number(&t, &integer)) return false;
    const char* first = t.data();
    const char* last = t.data() + t.size();
    if (integer) {
      if (t[0] == '-') {
        std::int64_t v = 0;
        const auto r = std::from_chars(first, last, v);
        if (r.ec != std::errc()) return false;
        *out = static_cast<double>(v);
      } else {
        std::uint64_t v = 0;
        const auto r = std::from_chars(first, last, v);
        if (r.ec != std::errc()) return false;
        *out = static_cast<double>(v);
      }
      return true;
    }
    const auto r = std::from_chars(first, last, *out);
    return r.ec == std::errc() && std::isfinite(*out);
  }

 private:
  static bool IsDigit(char c) { return c >= '0' && c <= '9'; }
  bool Digits() {
    const char* start = p_;
    while (p_ < end_ && IsDigit(*p_)) ++p_;
    return p_ > start;
  }

  const char* p_;
  const char* end_;
};

enum Seen : unsigned {
  kV = 1u << 0,
  kSeq = 1u << 1,
  kTUs = 1u << 2,
  kTicks = 1u << 3,
  kY = 1u << 4,
  kCh = 1u << 5,
  kApplied = 1u << 6,
};

bool ParseApplied(Cursor& c, Applied* a) {
  if (!c.Take('{')) return false;
  unsigned seen = 0;
  do {
    std::string_view key;
    if (!c.Key(&key)) return false;
    std::uint64_t v = 0;
    if (key == "seq" && (seen & 1u) == 0) {
      if (!c.Unsigned(kU64Max, &v)) return false;
      a->seq = v;
      seen |= 1u;
    } else if (key == "t_us" && (seen & 2u) == 0) {
      if (!c.Unsigned(kI64Max, &v)) return false;
      a->t_us = static_cast<std::int64_t>(v);
      seen |= 2u;
    } else {
      return false;
    }
  } while (c.Take(','));
  return c.Take('}') && seen == 3u;
}

bool ParseY(Cursor& c, std::size_t ny_min, std::size_t ny, std::vector<double>* y) {
  if (!c.Take('[')) return false;
  y->clear();
  if (c.Peek(']')) return false;  // empty: wrong size (ny >= 1)
  do {
    double d = 0.0;
    if (y->size() >= ny || !c.Double(&d)) return false;
    y->push_back(d);
  } while (c.Take(','));
  return c.Take(']') && y->size() >= ny_min && y->size() <= ny;
}

// True (and *m complete) when the payload is a measurement the DOM decoder accepts.
bool FastMeas(std::string_view payload, const Limits& limits, Meas* m) {
  Cursor c(payload);
  if (!c.Take('{')) return false;
  unsigned seen = 0;
  m->t_us.reset();
  m->ticks.reset();
  m->ch = 0;
  m->applied.reset();
  do {
    std::string_view key;
    if (!c.Key(&key)) return false;
    std::uint64_t v = 0;
    unsigned bit = 0;
    if (key == "v") {
      bit = kV;
      std::string_view t;
      bool integer = false;
      if (!c.Number(&t, &integer) || t != "1") return false;
    } else if (key == "seq") {
      bit = kSeq;
      if (!c.Unsigned(kU64Max, &v)) return false;
      m->seq = v;
    } else if (key == "t_us") {
      bit = kTUs;
      if (!c.Unsigned(kI64Max, &v)) return false;
      m->t_us = static_cast<std::int64_t>(v);
    } else if (key == "ticks") {
      bit = kTicks;
      if (!c.Unsigned(std::numeric_limits<std::uint32_t>::max(), &v)) return false;
      m->ticks = static_cast<std::uint32_t>(v);
    } else if (key == "y") {
      bit = kY;
      if (!ParseY(c, limits.ny_min > 0 ? std::min(limits.ny_min, limits.ny) : limits.ny, limits.ny,
                  &m->y))
        return false;
    } else if (key == "ch") {
      bit = kCh;
      if (!c.Unsigned(15, &v)) return false;
      m->ch = static_cast<std::uint32_t>(v);
    } else if (key == "applied") {
      bit = kApplied;
      Applied a;
      if (!ParseApplied(c, &a)) return false;
      m->applied = a;
    } else {
      return false;
    }
    if ((seen & bit) != 0) return false;  // duplicate key
    seen |= bit;
  } while (c.Take(','));
  if (!c.Take('}') || !c.AtEnd()) return false;
  const unsigned required = kV | kSeq | kY;
  const bool one_stamp = ((seen & kTUs) != 0) != ((seen & kTicks) != 0);
  return (seen & required) == required && one_stamp;
}

// ---------------------------------------------------------------------------------------------
// Encoding, byte for byte what nlohmann's dump() of the DOM in codec.cpp writes.

void AppendUnsigned(std::string* out, std::uint64_t v) {
  char buf[24];
  const auto r = std::to_chars(buf, buf + sizeof buf, v);
  out->append(buf, static_cast<std::size_t>(r.ptr - buf));
}

void AppendSigned(std::string* out, std::int64_t v) {
  char buf[24];
  const auto r = std::to_chars(buf, buf + sizeof buf, v);
  out->append(buf, static_cast<std::size_t>(r.ptr - buf));
}

// nlohmann writes finite doubles with its Grisu2 to_chars and non-finite ones as null.
void AppendDouble(std::string* out, double d) {
  if (!std::isfinite(d)) {
    out->append("null");
    return;
  }
  char buf[64];
  const char* end = nlohmann::detail::to_chars(buf, buf + sizeof buf, d);
  out->append(buf, static_cast<std::size_t>(end - buf));
}

void AppendVector(std::string* out, const std::vector<double>& v) {
  out->push_back('[');
  for (std::size_t i = 0; i < v.size(); ++i) {
    if (i > 0) out->push_back(',');
    AppendDouble(out, v[i]);
  }
  out->push_back(']');
}

}  // namespace

bool decode_meas(std::string_view payload, const Limits& limits, Meas* out, DecodeError* error) {
  if (payload.size() <= limits.max_payload_bytes && FastMeas(payload, limits, out)) return true;
  DecodeResult<Meas> r = decode_meas(payload, limits);
  if (!r.ok()) {
    if (error != nullptr) *error = r.error();
    return false;
  }
  Meas& m = r.value();
  out->seq = m.seq;
  out->t_us = m.t_us;
  out->ticks = m.ticks;
  out->y.assign(m.y.begin(), m.y.end());  // keeps out's capacity
  out->ch = m.ch;
  out->applied = m.applied;
  return true;
}

void encode(const Cmd& c, std::string* out) {
  out->clear();
  out->append("{\"apply_at_us\":");
  AppendSigned(out, c.apply_at_us);
  if (c.horizon) {
    out->append(",\"horizon\":{\"dt_us\":");
    AppendSigned(out, c.horizon->dt_us);
    out->append(",\"u\":[");
    for (std::size_t k = 0; k < c.horizon->u.size(); ++k) {
      if (k > 0) out->push_back(',');
      AppendVector(out, c.horizon->u[k]);
    }
    out->append("]}");
  }
  out->append(",\"in_reply_to\":");
  AppendUnsigned(out, c.in_reply_to);
  out->append(",\"seq\":");
  AppendUnsigned(out, c.seq);
  out->append(",\"t_us\":");
  AppendSigned(out, c.t_us);
  out->append(",\"u\":");
  AppendVector(out, c.u);
  out->append(",\"v\":");
  AppendSigned(out, kVersion);
  out->append(",\"valid_us\":");
  AppendSigned(out, c.valid_us);
  out->push_back('}');
}

}  // namespace aemc::proto
