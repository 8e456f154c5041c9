// Rejection reasons and the decode result type of the wire protocol codec.
#pragma once

#include <array>
#include <string>
#include <utility>
#include <variant>

namespace aemc::proto {

/// Why a payload was rejected. One reason per rejection; the daemon counts them per plant
/// under the names returned by to_string(Reject).
enum class Reject {
  kTooLarge,           ///< payload longer than Limits::max_payload_bytes (checked before parsing)
  kMalformedJson,      ///< not JSON text, a duplicate key, NaN/Infinity literals, nesting > 64
  kNotObject,          ///< JSON, but the top level is not an object
  kWrongVersion,       ///< "v" is an integer other than 1
  kMissingField,       ///< a required field is absent
  kUnknownField,       ///< a field this message type does not define
  kWrongType,          ///< e.g. a string for a number, 1.0 for an integer, true for a number
  kNonFinite,          ///< a number that overflows double (1e999)
  kOutOfRange,         ///< a value outside its documented range or set of names
  kWrongSize,          ///< an array whose length differs from the plant's (Limits) or the rule
  kConflictingFields,  ///< fields that exclude each other are both present (t_us and ticks)
};

/// Every Reject value, in declaration order (to pre-register counters).
inline constexpr std::array<Reject, 11> kAllRejects = {
    Reject::kTooLarge,     Reject::kMalformedJson, Reject::kNotObject,        Reject::kWrongVersion,
    Reject::kMissingField, Reject::kUnknownField,  Reject::kWrongType,        Reject::kNonFinite,
    Reject::kOutOfRange,   Reject::kWrongSize,     Reject::kConflictingFields};

/// Stable snake_case name of a reason ("too_large", "malformed_json", ...), used as a counter
/// name; never changes within protocol v1.
const char* to_string(Reject reason) noexcept;

/// A rejection: the reason, where, and what was wrong.
///
/// `field` is a JSON path into the payload ("seq", "applied.seq", "horizon.u[2]"), empty when
/// the payload as a whole is at fault. `field` and `detail` contain printable ASCII only: bytes
/// taken from the payload are escaped as \xNN and long values are cut, so both are safe to log
/// and to embed in JSON.
struct DecodeError {
  Reject reason = Reject::kMalformedJson;
  std::string field;
  std::string detail;
};

/// One line for logs: "wrong_type at applied.seq: expected an integer, got 1.0".
std::string to_string(const DecodeError& error);

/// Either a decoded message or the reason it was rejected.
template <typename T>
class DecodeResult {
 public:
  DecodeResult(T value) : v_(std::move(value)) {}            // NOLINT: implicit by design
  DecodeResult(DecodeError error) : v_(std::move(error)) {}  // NOLINT: implicit by design

  /// True when the payload was accepted.
  bool ok() const noexcept { return v_.index() == 0; }
  explicit operator bool() const noexcept { return ok(); }

  /// The message. @pre ok(); @throws std::bad_variant_access otherwise.
  const T& value() const& { return std::get<0>(v_); }
  T& value() & { return std::get<0>(v_); }
  T&& value() && { return std::get<0>(std::move(v_)); }

  /// The rejection. @pre !ok(); @throws std::bad_variant_access otherwise.
  const DecodeError& error() const { return std::get<1>(v_); }

 private:
  std::variant<T, DecodeError> v_;
};

}  // namespace aemc::proto
