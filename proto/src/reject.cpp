// Names of the rejection reasons.
#include "aemc/proto/reject.h"

namespace aemc::proto {

const char* to_string(Reject reason) noexcept {
  switch (reason) {
    case Reject::kTooLarge:
      return "too_large";
    case Reject::kMalformedJson:
      return "malformed_json";
    case Reject::kNotObject:
      return "not_object";
    case Reject::kWrongVersion:
      return "wrong_version";
    case Reject::kMissingField:
      return "missing_field";
    case Reject::kUnknownField:
      return "unknown_field";
    case Reject::kWrongType:
      return "wrong_type";
    case Reject::kNonFinite:
      return "non_finite";
    case Reject::kOutOfRange:
      return "out_of_range";
    case Reject::kWrongSize:
      return "wrong_size";
    case Reject::kConflictingFields:
      return "conflicting_fields";
  }
  return "unknown";
}

std::string to_string(const DecodeError& error) {
  std::string s = to_string(error.reason);
  if (!error.field.empty()) s += " at " + error.field;
  if (!error.detail.empty()) s += ": " + error.detail;
  return s;
}

}  // namespace aemc::proto
