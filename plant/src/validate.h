// Internal helpers for set-up validation: throw std::invalid_argument naming field, value, range.
#pragma once

#include <cstdint>
#include <string>

namespace aemc::plant::detail {

/// Shortest decimal text that round-trips the value (so messages show what the user wrote).
std::string format_number(double value);
std::string format_number(std::int64_t value);

/// Throws std::invalid_argument("<field> = <value> <what>").
[[noreturn]] void fail(const std::string& field, const std::string& value, const std::string& what);

void require_finite(const std::string& field, double value);
/// value in [lo, hi] (inclusive); use +-infinity for an open-ended range.
void require_range(const std::string& field, double value, double lo, double hi);
/// value > 0 and finite.
void require_positive(const std::string& field, double value);
/// value >= 0 and finite.
void require_non_negative(const std::string& field, double value);
/// value in [0, 1].
void require_probability(const std::string& field, double value);
/// lo <= value <= hi.
void require_range(const std::string& field, std::int64_t value, std::int64_t lo, std::int64_t hi);

/// a + b saturated to the int64 range (time arithmetic on untrusted values never overflows).
std::int64_t saturating_add(std::int64_t a, std::int64_t b);
/// a * b saturated to the int64 range.
std::int64_t saturating_mul(std::int64_t a, std::int64_t b);

}  // namespace aemc::plant::detail
