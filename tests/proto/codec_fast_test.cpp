// The per-message codec paths against the DOM codec: decode_meas into a reused Meas gives the
// DOM decoder's verdict, value and DecodeError for every payload (hand-picked edge cases and
// seeded random mutations); encode into a reused buffer writes nlohmann's dump() byte for byte;
// neither allocates once its buffers are warm.
#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <new>
#include <nlohmann/json.hpp>
#include <random>
#include <string>
#include <vector>

#include "aemc/proto/codec.h"

// Counts heap allocations of this test program (the no-allocation tests read it). GCC sees
// malloc/free through the inlined replacements and warns of a mismatch that is none.
#pragma GCC diagnostic ignored "-Wmismatched-new-delete"
namespace {
std::atomic<std::uint64_t> g_allocations{0};
}  // namespace

void* operator new(std::size_t n) {
  g_allocations.fetch_add(1, std::memory_order_relaxed);
  if (void* p = std::malloc(n == 0 ? 1 : n)) return p;
  throw std::bad_alloc();
}
void operator delete(void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }

namespace aemc::proto {
namespace {

Limits MeasLimits(std::size_t ny) {
  Limits l;
  l.ny = ny;
  l.max_payload_bytes = 512;
  return l;
}

// Same bits, so -0.0 and 0.0 differ (the fast path must not turn one into the other).
bool SameBits(const std::vector<double>& a, const std::vector<double>& b) {
  if (a.size() != b.size()) return false;
  for (std::size_t i = 0; i < a.size(); ++i) {
    if (std::memcmp(&a[i], &b[i], sizeof(double)) != 0) return false;
  }
  return true;
}

// The reference verdict (DOM decoder) against the reused-message form, from a dirty *out.
void ExpectAgree(const std::string& payload, const Limits& limits) {
  SCOPED_TRACE(payload);
  const DecodeResult<Meas> ref = decode_meas(payload, limits);
  Meas out;
  out.seq = 99;
  out.t_us = 5;
  out.ticks = 6;
  out.ch = 7;
  out.applied = Applied{1, 2};
  out.y = {1.0, 2.0, 3.0};
  DecodeError err;
  const bool ok = decode_meas(payload, limits, &out, &err);
  ASSERT_EQ(ok, ref.ok());
  if (ok) {
    EXPECT_EQ(out, ref.value());
    EXPECT_TRUE(SameBits(out.y, ref.value().y));
  } else {
    EXPECT_EQ(err.reason, ref.error().reason);
    EXPECT_EQ(err.field, ref.error().field);
    EXPECT_EQ(err.detail, ref.error().detail);
  }
}

TEST(ProtoCodecFast, AgreesWithTheDomDecoderOnEdgeCases) {
  const std::vector<std::string> payloads = {
      R"({"v":1,"seq":7,"t_us":1250000,"y":[0.5,-2]})",
      R"({"y":[0.5,-2],"t_us":1250000,"seq":7,"v":1})",
      " \t\r\n{ \"v\" : 1 , \"seq\" : 0 , \"ticks\" : 4294967295 , \"y\" : [ 1e5 , -0 ] } \n",
      R"({"v":1,"seq":18446744073709551615,"t_us":9223372036854775807,"y":[1,2]})",
      R"({"v":1,"seq":18446744073709551616,"t_us":1,"y":[1,2]})",
      R"({"v":1,"seq":1,"t_us":9223372036854775808,"y":[1,2]})",
      R"({"v":1,"seq":1,"ticks":4294967296,"y":[1,2]})",
      R"({"v":1,"seq":1,"t_us":1,"y":[-0.0,0.0]})",
      R"({"v":1,"seq":1,"t_us":1,"y":[-0,0]})",
      R"({"v":1,"seq":1,"t_us":1,"y":[1E-400,4.9e-324]})",
      R"({"v":1,"seq":1,"t_us":1,"y":[1e308,1e309]})",
      R"({"v":1,"seq":1,"t_us":1,"y":[-9223372036854775808,18446744073709551615]})",
      R"({"v":1,"seq":1,"t_us":1,"y":[-9223372036854775809,18446744073709551616]})",
      R"({"v":1,"seq":1,"t_us":1,"y":[0.1,0.30000000000000004]})",
      R"({"v":1,"seq":1,"t_us":1,"y":[1,2],"ch":15,"applied":{"t_us":3,"seq":2}})",
      R"({"v":1,"seq":1,"t_us":1,"y":[1,2],"ch":16})",
      R"({"v":1,"seq":1,"t_us":1,"y":[1,2],"applied":{"seq":2}})",
      R"({"v":1,"seq":1,"t_us":1,"y":[1,2],"applied":{"seq":2,"t_us":3,"x":1}})",
      R"({"v":1,"seq":1,"t_us":1,"y":[1,2],"applied":{"seq":2,"seq":2,"t_us":3}})",
      R"({"v":1,"seq":1,"t_us":1,"ticks":2,"y":[1,2]})",
      R"({"v":1,"seq":1,"y":[1,2]})",
      R"({"v":1,"seq":1,"t_us":1,"y":[1,2,3]})",
      R"({"v":1,"seq":1,"t_us":1,"y":[1]})",
      R"({"v":1,"seq":1,"t_us":1,"y":[]})",
      R"({"v":1,"seq":1,"t_us":1,"y":[1,2],"seq":2})",
      R"({"v":1,"seq":1,"t_us":1,"y":[1,2],"zz":2,"aa":3})",
      R"({"v":1.0,"seq":1,"t_us":1,"y":[1,2]})",
      R"({"v":2,"seq":1,"t_us":1,"y":[1,2]})",
      R"({"seq":1,"t_us":1,"y":[1,2]})",
      R"({"v":1,"seq":-0,"t_us":-0,"y":[1,2]})",
      R"({"v":1,"seq":1,"t_us":-1,"y":[1,2]})",
      R"({"v":1,"seq":1.5,"t_us":1,"y":[1,2]})",
      R"({"v":1,"seq":1e0,"t_us":1,"y":[1,2]})",
      R"({"v":1,"seq":true,"t_us":1,"y":[1,2]})",
      R"({"v":1,"seq":"1","t_us":1,"y":[1,2]})",
      R"({"v":1,"seq":1,"t_us":1,"y":[1,null]})",
      R"({"v":1,"seq":1,"t_us":1,"y":[1,NaN]})",
      R"({"v":1,"seq":01,"t_us":1,"y":[1,2]})",
      R"({"v":1,"seq":1,"t_us":1,"y":[1.,2]})",
      R"({"v":1,"seq":1,"t_us":1,"y":[.5,2]})",
      R"({"v":1,"seq":1,"t_us":1,"y":[1,2],})",
      R"({"v":1,"seq":1,"t_us":1,"y":[1,2]} x)",
      R"({"v":1,"seq":1,"t_us":1,"y":[1,2]}{})",
      R"({"\u0076":1,"seq":1,"t_us":1,"y":[1,2]})",
      "\xef\xbb\xbf{\"v\":1,\"seq\":1,\"t_us\":1,\"y\":[1,2]}",
      "{\"v\":1,\"seq\":1,\"t_us\":1,\"y\":[1,2]}\0",
      R"([1,2])",
      R"("text")",
      R"({})",
      "",
      R"({"v":1,"seq":1,"t_us":1,"y":[1,2])",
      R"({"v":1,"seq":1,"t_us":1,"y":[[1],2]})",
      R"({"v":1,"seq":1,"t_us":1,"y":{"a":1}})",
      R"({"v":1,"seq":1,"t_us":1,"y":[1,2],"applied":[1]})",
      R"({"v":1,"seq":1,"t_us":1,"y":[1,2],"applied":{}})",
      std::string(600, ' ') + R"({"v":1,"seq":1,"t_us":1,"y":[1,2]})",
  };
  for (const auto& p : payloads) ExpectAgree(p, MeasLimits(2));
}

// Seeded random edits (replace, insert, delete a byte; swap in a token) of valid payloads.
TEST(ProtoCodecFast, AgreesWithTheDomDecoderOnMutations) {
  const std::vector<std::string> seeds = {
      R"({"v":1,"seq":12345,"t_us":1250000,"y":[0.5,-2.25],"ch":3,"applied":{"seq":6,"t_us":1240000}})",
      R"({"applied":{"seq":6,"t_us":1240000},"seq":7,"ticks":4000000000,"v":1,"y":[1e-3,7]})",
  };
  const std::string alphabet = "{}[]:,\"-+.eE0123456789 \\tnuly_avsqchip\x01\xff";
  const std::vector<std::string> tokens = {
      "-0",      "1e999", "true", "null", "\"v\"", "1.0", "[]", "{}", "18446744073709551616",
      ",\"v\":1"};
  std::mt19937 rng(20261201);  // fixed: the run is reproducible
  int checked = 0;
  for (int iter = 0; iter < 20000; ++iter) {
    std::string p = seeds[static_cast<std::size_t>(iter) % seeds.size()];
    const int edits = 1 + static_cast<int>(rng() % 3);
    for (int e = 0; e < edits && !p.empty(); ++e) {
      const std::size_t at = rng() % p.size();
      switch (rng() % 4) {
        case 0:
          p[at] = alphabet[rng() % alphabet.size()];
          break;
        case 1:
          p.insert(at, 1, alphabet[rng() % alphabet.size()]);
          break;
        case 2:
          p.erase(at, 1);
          break;
        default:
          p.insert(at, tokens[rng() % tokens.size()]);
          break;
      }
    }
    ExpectAgree(p, MeasLimits(2));
    if (::testing::Test::HasFailure()) break;
    ++checked;
  }
  EXPECT_EQ(checked, 20000);
}

// The encoding codec.cpp used to build: nlohmann's DOM, dumped.
std::string DomEncode(const Cmd& c) {
  nlohmann::json j = {{"v", kVersion},         {"seq", c.seq}, {"in_reply_to", c.in_reply_to},
                      {"t_us", c.t_us},        {"u", c.u},     {"apply_at_us", c.apply_at_us},
                      {"valid_us", c.valid_us}};
  if (c.horizon) j["horizon"] = {{"dt_us", c.horizon->dt_us}, {"u", c.horizon->u}};
  return j.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
}

TEST(ProtoCodecFast, EncodesCommandsAsTheDomDid) {
  std::mt19937_64 rng(42);
  std::uniform_real_distribution<double> uniform(-1000.0, 1000.0);
  const std::vector<double> specials = {0.0,     -0.0,   1.0,    -1.0,  0.1,    1e15,
                                        1e16,    1e20,   1e-4,   1e-5,  1e-300, 4.9e-324,
                                        1.7e308, 123.25, 2.5e-7, 1e300, 0.3,    100.0};
  std::string buf;
  for (int iter = 0; iter < 5000; ++iter) {
    Cmd c;
    c.seq = rng();
    c.in_reply_to = rng() % 1000000;
    c.t_us = static_cast<std::int64_t>(rng()) * (iter % 2 == 0 ? 1 : -1);
    c.apply_at_us = static_cast<std::int64_t>(rng() >> 1);
    c.valid_us = 1 + static_cast<std::int64_t>(rng() % 1000000000);
    auto value = [&] {
      // exp2 of a wide range, so magnitudes from subnormal to huge are exercised
      if (rng() % 3 == 0) return specials[rng() % specials.size()];
      const double scale = std::ldexp(1.0, static_cast<int>(rng() % 2000) - 1000);
      return uniform(rng) * scale;
    };
    const std::size_t nu = 1 + rng() % 3;
    for (std::size_t i = 0; i < nu; ++i) c.u.push_back(value());
    if (iter % 3 == 0) {
      Horizon h;
      h.dt_us = 1 + static_cast<std::int64_t>(rng() % 100000);
      for (std::size_t k = 0; k < 1 + rng() % 4; ++k) {
        std::vector<double> u;
        for (std::size_t i = 0; i < nu; ++i) u.push_back(value());
        h.u.push_back(u);
      }
      c.horizon = h;
    }
    encode(c, &buf);
    ASSERT_EQ(buf, DomEncode(c));
    ASSERT_EQ(encode(c), buf);
  }
  Cmd nan;
  nan.u = {std::nan(""), std::numeric_limits<double>::infinity()};
  encode(nan, &buf);
  EXPECT_EQ(buf, DomEncode(nan));  // nlohmann writes null; decode rejects it
}

TEST(ProtoCodecFast, NoAllocationOnceWarm) {
  const Limits limits = MeasLimits(2);
  const std::string payload =
      R"({"applied":{"seq":6,"t_us":1240000},"seq":7,"t_us":1250000,"v":1,"y":[0.123456789012345678,-2.5]})";
  Meas m;
  DecodeError err;
  ASSERT_TRUE(decode_meas(payload, limits, &m, &err));  // warms m.y
  Cmd c;
  c.u = {0.123456789012345678};
  c.seq = 1234567890123456789u;
  c.t_us = 1234567890123;
  c.valid_us = 300000;
  std::string buf;
  encode(c, &buf);  // warms buf
  const std::uint64_t before = g_allocations.load();
  for (int k = 0; k < 100; ++k) {
    ASSERT_TRUE(decode_meas(payload, limits, &m, &err));
    ++c.seq;
    encode(c, &buf);
  }
  EXPECT_EQ(g_allocations.load() - before, 0u);
  EXPECT_EQ(m.seq, 7u);
}

}  // namespace
}  // namespace aemc::proto
