// libFuzzer target for the protocol v1 codec: decoding any input as every message type never
// crashes, and every accepted message re-encodes to a payload that decodes to the same message.
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <string>
#include <string_view>

#include "aemc/proto/codec.h"

namespace {

using namespace aemc::proto;

[[noreturn]] void fail(const char* type, const std::string& why, std::string_view input,
                       const std::string& encoded) {
  std::fprintf(stderr, "fuzz_codec: %s: %s\n  input:   %.*s\n  encoded: %s\n", type, why.c_str(),
               static_cast<int>(input.size()), input.data(), encoded.c_str());
  std::abort();
}

// decode(encode(x)) == x, and the canonical form is a fixed point: encode(decode(e)) == e.
// The re-decode has no size cap: canonical text can be longer than the input ("1" -> "1.0").
template <typename Msg, typename Decode>
void check(const char* type, std::string_view input, const Limits& limits, Decode decode) {
  const DecodeResult<Msg> first = decode(input, limits);
  if (!first.ok()) {
    // Rejections must carry a reason name and printable text.
    if (to_string(first.error().reason) == std::string("unknown")) {
      fail(type, "rejection without a valid reason", input, "");
    }
    for (const char c : first.error().field + first.error().detail) {
      if (static_cast<unsigned char>(c) < 0x20 || static_cast<unsigned char>(c) >= 0x7f) {
        fail(type, "non-printable byte in error: " + to_string(first.error()), input, "");
      }
    }
    return;
  }
  Limits unbounded = limits;
  unbounded.max_payload_bytes = std::numeric_limits<std::size_t>::max();
  const std::string encoded = encode(first.value());
  const DecodeResult<Msg> second = decode(encoded, unbounded);
  if (!second.ok())
    fail(type, "re-encoded payload rejected: " + to_string(second.error()), input, encoded);
  if (!(second.value() == first.value())) fail(type, "decode(encode(x)) != x", input, encoded);
  if (encode(second.value()) != encoded) fail(type, "canonical form is not stable", input, encoded);
}

void check_all(std::string_view input, const Limits& limits) {
  check<Meas>("meas", input, limits,
              [](std::string_view p, const Limits& l) { return decode_meas(p, l); });
  check<Cmd>("cmd", input, limits,
             [](std::string_view p, const Limits& l) { return decode_cmd(p, l); });
  check<Target>("target", input, limits,
                [](std::string_view p, const Limits& l) { return decode_target(p, l); });
  check<State>("state", input, limits,
               [](std::string_view p, const Limits& l) { return decode_state(p, l); });
  check<Status>("status", input, limits,
                [](std::string_view p, const Limits& l) { return decode_status(p, l); });
  check<Checkpoint>("checkpoint", input, limits,
                    [](std::string_view p, const Limits& l) { return decode_checkpoint(p, l); });
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view input(reinterpret_cast<const char*>(data), size);
  // The default plant (one output, one input) and a wider one with a short horizon.
  check_all(input, Limits{});
  Limits wide;
  wide.ny = 2;
  wide.nu = 2;
  wide.max_horizon = 4;
  check_all(input, wide);
  return 0;
}
