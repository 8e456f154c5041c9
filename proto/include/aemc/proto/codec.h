// Strict JSON codec for the wire protocol v1 payloads: decode validates, encode is canonical.
#pragma once

#include <cstddef>
#include <string>
#include <string_view>

#include "aemc/proto/messages.h"
#include "aemc/proto/reject.h"

namespace aemc::proto {

/// Per-plant decoding limits. Vector sizes are the plant's; the schema files cannot know them.
struct Limits {
  std::size_t max_payload_bytes = 4096;  ///< Longer payloads are rejected before parsing.
  std::size_t ny = 1;                    ///< Size of Meas::y (the largest, with ny_min).
  /// Smallest size of Meas::y: a plant whose sensor channels measure different numbers of
  /// rows accepts ny_min..ny here and checks the size per channel (ControllerUnit); 0: ny.
  std::size_t ny_min = 0;
  std::size_t nu = 1;                    ///< Size of Cmd::u and of each Horizon::u[k].
  /// Maximum number of Horizon::u entries; at most the loop core's capacity
  /// (control::kMaxHorizon, 32), which loop_messages.h checks at compile time.
  std::size_t max_horizon = 32;

  /// True when every member is >= 1; otherwise writes which one is not (if error != nullptr).
  bool is_valid(std::string* error) const;
};

/// Decoding rules shared by every decode_*():
///  - never throws; the result holds the message or a DecodeError;
///  - payload size > limits.max_payload_bytes -> kTooLarge, before any parsing;
///  - exactly one JSON object (surrounding whitespace allowed), no duplicate keys;
///  - "v" is checked first (a later version reports kWrongVersion, not its new fields),
///    then unknown fields, then the fields in the order documented in docs/protocol.md;
///  - integers must be JSON integers ("1", not "1.0" or "1e0"); booleans are not numbers;
///  - numbers must be finite (1e999 parses to infinity and is rejected as kNonFinite).
/// The first violation found is reported.
DecodeResult<Meas> decode_meas(std::string_view payload, const Limits& limits);
DecodeResult<Cmd> decode_cmd(std::string_view payload, const Limits& limits);
/// Target, State and Status have no plant-sized vectors: only max_payload_bytes is used.
DecodeResult<Target> decode_target(std::string_view payload, const Limits& limits = Limits{});
DecodeResult<State> decode_state(std::string_view payload, const Limits& limits = Limits{});
DecodeResult<Status> decode_status(std::string_view payload, const Limits& limits = Limits{});
/// Checkpoint: Limits::nu sizes the commands' u and horizon entries; x sizes are checked by the
/// receiving loop (at most kCheckpointMaxStates here). Its payloads are larger than a
/// measurement's: give a max_payload_bytes that fits kCheckpointMaxCommands commands.
DecodeResult<Checkpoint> decode_checkpoint(std::string_view payload, const Limits& limits);

/// decode_meas() into a message the caller keeps between calls: true and *out overwritten (y
/// reuses its capacity, so no allocation once it holds limits.ny values) when the payload is
/// accepted; false and *error set (if error != nullptr) when it is rejected, with the same
/// reason, field and detail as decode_meas(payload, limits), *out then being unspecified but
/// valid. The per-message form of the server; never throws.
bool decode_meas(std::string_view payload, const Limits& limits, Meas* out, DecodeError* error);

/// Canonical encoding: compact JSON, keys sorted, integers as JSON integers, doubles in the
/// shortest form that parses back to the same value, optional fields omitted when not
/// engaged, and defaulted fields (Meas::ch == 0, Target::Mode::kPosition) omitted.
/// decode(encode(x)) == x and encode(decode(p)) is p in canonical form, for every x that
/// satisfies the decoding rules (and p that decodes).
///
/// @pre x satisfies the decoding rules; encode does not check it and never throws. A
/// violation (NaN, a size, a bad id, invalid UTF-8, which is replaced by U+FFFD) gives a
/// payload that decode rejects. The encoded size can exceed the input size of the payload it
/// came from (1 -> 1.0): a receiver's max_payload_bytes must allow for what the sender emits.
std::string encode(const Meas& m);
std::string encode(const Cmd& c);
std::string encode(const Target& t);
std::string encode(const State& s);
std::string encode(const Status& s);
std::string encode(const Checkpoint& c);
/// encode(c) written over *out: no allocation when out's capacity suffices.
void encode(const Cmd& c, std::string* out);

/// Wire names: "position"/"velocity", "online"/"offline".
const char* to_string(Target::Mode mode) noexcept;
const char* to_string(Status::State state) noexcept;

}  // namespace aemc::proto
