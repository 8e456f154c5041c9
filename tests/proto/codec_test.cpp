// Unit tests of the protocol v1 codec: round trips, canonical form, every rejection reason.
#include "aemc/proto/codec.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cstdint>
#include <limits>
#include <set>
#include <string>
#include <vector>

namespace aemc::proto {
namespace {

Limits plant_limits(std::size_t ny, std::size_t nu) {
  Limits l;
  l.ny = ny;
  l.nu = nu;
  return l;
}

const Limits kOneByOne = plant_limits(1, 1);

// True if every byte is printable ASCII (the promise DecodeError makes about field and detail).
bool printable_ascii(const std::string& s) {
  return std::all_of(s.begin(), s.end(), [](char c) {
    const auto u = static_cast<unsigned char>(c);
    return u >= 0x20 && u < 0x7f;
  });
}

// ---------------------------------------------------------------------------------------------
// Round trips. Expected canonical strings are written out by hand from the encoding rules in
// codec.h (sorted keys, compact, doubles with a fraction, defaults omitted).

TEST(ProtoCodecRoundTrip, MeasWithPlantTime) {
  const auto r = decode_meas(R"({"v":1,"seq":7,"t_us":1250000,"y":[0.5,-2],"ch":3,
                                 "applied":{"seq":6,"t_us":1240000}})",
                             plant_limits(2, 1));
  ASSERT_TRUE(r.ok()) << to_string(r.error());
  const Meas& m = r.value();
  EXPECT_EQ(m.seq, 7u);
  ASSERT_TRUE(m.t_us.has_value());
  EXPECT_EQ(*m.t_us, 1250000);
  EXPECT_FALSE(m.ticks.has_value());
  EXPECT_EQ(m.y, (std::vector<double>{0.5, -2.0}));
  EXPECT_EQ(m.ch, 3u);
  ASSERT_TRUE(m.applied.has_value());
  EXPECT_EQ(m.applied->seq, 6u);
  EXPECT_EQ(m.applied->t_us, 1240000);
  const std::string canonical =
      R"({"applied":{"seq":6,"t_us":1240000},"ch":3,"seq":7,"t_us":1250000,"v":1,"y":[0.5,-2.0]})";
  EXPECT_EQ(encode(m), canonical);
  const auto again = decode_meas(canonical, plant_limits(2, 1));
  ASSERT_TRUE(again.ok());
  EXPECT_EQ(again.value(), m);
}

TEST(ProtoCodecRoundTrip, MeasWithTicksAndDefaults) {
  const auto r = decode_meas(R"({"v":1,"seq":0,"ticks":4294967295,"y":[3]})", kOneByOne);
  ASSERT_TRUE(r.ok()) << to_string(r.error());
  EXPECT_EQ(r.value().ticks, std::optional<std::uint32_t>(4294967295u));
  EXPECT_FALSE(r.value().t_us.has_value());
  EXPECT_EQ(r.value().ch, 0u);
  EXPECT_FALSE(r.value().applied.has_value());
  EXPECT_EQ(encode(r.value()), R"({"seq":0,"ticks":4294967295,"v":1,"y":[3.0]})");
  // ch 0 is the default and is omitted.
  const auto with_ch0 =
      decode_meas(R"({"v":1,"seq":0,"ticks":4294967295,"y":[3],"ch":0})", kOneByOne);
  ASSERT_TRUE(with_ch0.ok());
  EXPECT_EQ(with_ch0.value(), r.value());
}

TEST(ProtoCodecRoundTrip, MeasExtremeValues) {
  const std::string p = R"({"v":1,"seq":18446744073709551615,"t_us":9223372036854775807,)"
                        R"("y":[1.7976931348623157e308,-5e-324,-0.0]})";
  const auto r = decode_meas(p, plant_limits(3, 1));
  ASSERT_TRUE(r.ok()) << to_string(r.error());
  EXPECT_EQ(r.value().seq, std::numeric_limits<std::uint64_t>::max());
  EXPECT_EQ(*r.value().t_us, std::numeric_limits<std::int64_t>::max());
  EXPECT_EQ(r.value().y[0], std::numeric_limits<double>::max());
  EXPECT_EQ(r.value().y[1], -std::numeric_limits<double>::denorm_min());
  const auto again = decode_meas(encode(r.value()), plant_limits(3, 1));
  ASSERT_TRUE(again.ok()) << to_string(again.error());
  EXPECT_EQ(again.value(), r.value());
  EXPECT_TRUE(std::signbit(again.value().y[2]));
}

TEST(ProtoCodecRoundTrip, DoublesSurviveExactly) {
  // Values whose shortest decimal form needs 17 digits, or is long in other ways.
  const std::vector<double> values = {
      0.1, 1.0 / 3.0, 2.0 / 3.0, 1e-300, 123456789.123456789, -9007199254740993.0, 6.02214076e23};
  for (const double v : values) {
    Meas m;
    m.seq = 1;
    m.t_us = 2;
    m.y = {v};
    const auto r = decode_meas(encode(m), kOneByOne);
    ASSERT_TRUE(r.ok()) << to_string(r.error());
    EXPECT_EQ(r.value().y[0], v) << encode(m);
  }
}

TEST(ProtoCodecRoundTrip, CmdWithHorizon) {
  const auto r = decode_cmd(R"({"v":1,"seq":12,"in_reply_to":7,"t_us":-5,"apply_at_us":2080000,
                                "u":[1.5,0],"horizon":{"dt_us":40000,"u":[[1,2],[3,4]]},
                                "valid_us":200000})",
                            plant_limits(1, 2));
  ASSERT_TRUE(r.ok()) << to_string(r.error());
  const Cmd& c = r.value();
  EXPECT_EQ(c.seq, 12u);
  EXPECT_EQ(c.in_reply_to, 7u);
  EXPECT_EQ(c.t_us, -5);
  EXPECT_EQ(c.apply_at_us, 2080000);
  EXPECT_EQ(c.u, (std::vector<double>{1.5, 0.0}));
  ASSERT_TRUE(c.horizon.has_value());
  EXPECT_EQ(c.horizon->dt_us, 40000);
  EXPECT_EQ(c.horizon->u, (std::vector<std::vector<double>>{{1, 2}, {3, 4}}));
  EXPECT_EQ(c.valid_us, 200000);
  const std::string canonical =
      R"({"apply_at_us":2080000,"horizon":{"dt_us":40000,"u":[[1.0,2.0],[3.0,4.0]]},)"
      R"("in_reply_to":7,"seq":12,"t_us":-5,"u":[1.5,0.0],"v":1,"valid_us":200000})";
  EXPECT_EQ(encode(c), canonical);
  const auto again = decode_cmd(canonical, plant_limits(1, 2));
  ASSERT_TRUE(again.ok());
  EXPECT_EQ(again.value(), c);
}

TEST(ProtoCodecRoundTrip, CmdApplyOnArrivalWithoutHorizon) {
  const auto r =
      decode_cmd(R"({"v":1,"seq":1,"in_reply_to":1,"t_us":0,"apply_at_us":0,"u":[2],"valid_us":1})",
                 kOneByOne);
  ASSERT_TRUE(r.ok()) << to_string(r.error());
  EXPECT_EQ(r.value().apply_at_us, 0);
  EXPECT_FALSE(r.value().horizon.has_value());
  EXPECT_EQ(encode(r.value()),
            R"({"apply_at_us":0,"in_reply_to":1,"seq":1,"t_us":0,"u":[2.0],"v":1,"valid_us":1})");
}

TEST(ProtoCodecRoundTrip, Target) {
  const auto r =
      decode_target(R"({"v":1,"r":-0.25,"mode":"velocity","limits":{"v_max":2,"a_max":0.5}})");
  ASSERT_TRUE(r.ok()) << to_string(r.error());
  EXPECT_EQ(r.value().r, -0.25);
  EXPECT_EQ(r.value().mode, Target::Mode::kVelocity);
  ASSERT_TRUE(r.value().limits.has_value());
  EXPECT_EQ(r.value().limits->v_max, std::optional<double>(2.0));
  EXPECT_EQ(r.value().limits->a_max, std::optional<double>(0.5));
  EXPECT_EQ(encode(r.value()),
            R"({"limits":{"a_max":0.5,"v_max":2.0},"mode":"velocity","r":-0.25,"v":1})");

  const auto minimal = decode_target(R"({"v":1,"r":3,"mode":"position","limits":{}})");
  ASSERT_TRUE(minimal.ok()) << to_string(minimal.error());
  EXPECT_EQ(minimal.value().mode, Target::Mode::kPosition);
  ASSERT_TRUE(minimal.value().limits.has_value());
  EXPECT_FALSE(minimal.value().limits->v_max.has_value());
  EXPECT_EQ(encode(minimal.value()), R"({"limits":{},"r":3.0,"v":1})");
}

// A multi-input plant's target: one number per reference axis; r is axis 0's. More axes than
// any plant has, an empty array or a non-number entry are refused, naming the field.
TEST(ProtoCodecRoundTrip, TargetPerAxis) {
  const auto r = decode_target(R"({"v":1,"r":[1.5,-0.5]})");
  ASSERT_TRUE(r.ok()) << to_string(r.error());
  EXPECT_EQ(r.value().r, 1.5);
  EXPECT_EQ(r.value().r_axes, (std::vector<double>{1.5, -0.5}));
  EXPECT_EQ(encode(r.value()), R"({"r":[1.5,-0.5],"v":1})");
  EXPECT_TRUE(decode_target(R"({"v":1,"r":2})").value().r_axes.empty());
  for (const char* bad :
       {R"({"v":1,"r":[1,2,3,4]})", R"({"v":1,"r":[]})", R"({"v":1,"r":[1,"x"]})"}) {
    const auto b = decode_target(bad);
    ASSERT_FALSE(b.ok()) << bad;
    EXPECT_NE(to_string(b.error()).find("r"), std::string::npos) << to_string(b.error());
  }
}

TEST(ProtoCodecRoundTrip, State) {
  const auto r = decode_state(R"({"v":1,"t_us":100,"plant_t_us":90,"x_hat":[1,2],"d_hat":[],
      "T_s":0.04,"eig_obs":[[0.9,0.1],[0.9,-0.1]],"eig_ctl":[],"delay_s":null,
      "counters":{"received":10,"rejected_wrong_type":18446744073709551615}})");
  ASSERT_TRUE(r.ok()) << to_string(r.error());
  const State& s = r.value();
  EXPECT_EQ(s.x_hat, (std::vector<double>{1, 2}));
  EXPECT_TRUE(s.d_hat.empty());
  EXPECT_EQ(s.T_s, 0.04);
  ASSERT_EQ(s.eig_obs.size(), 2u);
  EXPECT_EQ(s.eig_obs[1], std::complex<double>(0.9, -0.1));
  EXPECT_FALSE(s.delay_s.has_value());
  EXPECT_EQ(s.counters.at("rejected_wrong_type"), std::numeric_limits<std::uint64_t>::max());
  const std::string canonical =
      R"({"T_s":0.04,"counters":{"received":10,"rejected_wrong_type":18446744073709551615},)"
      R"("d_hat":[],"delay_s":null,"eig_ctl":[],"eig_obs":[[0.9,0.1],[0.9,-0.1]],)"
      R"("plant_t_us":90,"t_us":100,"v":1,"x_hat":[1.0,2.0]})";
  EXPECT_EQ(encode(s), canonical);

  State learned = s;
  learned.delay_s = 0.83;
  const auto again = decode_state(encode(learned));
  ASSERT_TRUE(again.ok()) << to_string(again.error());
  EXPECT_EQ(again.value().delay_s, std::optional<double>(0.83));
  EXPECT_EQ(again.value(), learned);
  EXPECT_FALSE(again.value().r_ref.has_value());  // absent on the wire: absent decoded
}

TEST(ProtoCodecRoundTrip, StateWithReference) {
  const auto r = decode_state(R"({"v":1,"t_us":100,"plant_t_us":90,"x_hat":[1,2],"d_hat":[],
      "T_s":0.04,"eig_obs":[],"eig_ctl":[],"delay_s":null,"counters":{},"r_ref":[2.5]})");
  ASSERT_TRUE(r.ok()) << to_string(r.error());
  EXPECT_EQ(r.value().r_ref, std::optional<std::vector<double>>(std::vector<double>{2.5}));
  const std::string canonical =
      R"({"T_s":0.04,"counters":{},"d_hat":[],"delay_s":null,"eig_ctl":[],"eig_obs":[],)"
      R"("plant_t_us":90,"r_ref":[2.5],"t_us":100,"v":1,"x_hat":[1.0,2.0]})";
  EXPECT_EQ(encode(r.value()), canonical);

  State two = r.value();
  two.r_ref = std::vector<double>{-0.125, 3.0};
  const auto again = decode_state(encode(two));
  ASSERT_TRUE(again.ok()) << to_string(again.error());
  EXPECT_EQ(again.value(), two);
  State none = two;
  none.r_ref.reset();
  EXPECT_NE(none, two);  // the field takes part in equality
  EXPECT_EQ(encode(none).find("r_ref"), std::string::npos);
}

TEST(ProtoCodecRoundTrip, Status) {
  const auto r = decode_status(
      R"({"v":1,"state":"online","version":"0.1.0 \u00e9","plants":["rotary-1","mass_2"],)"
      R"("t_us":-1})");
  ASSERT_TRUE(r.ok()) << to_string(r.error());
  EXPECT_EQ(r.value().state, Status::State::kOnline);
  EXPECT_EQ(r.value().version, std::optional<std::string>("0.1.0 \xc3\xa9"));
  EXPECT_EQ(r.value().plants, (std::optional<std::vector<std::string>>{{"rotary-1", "mass_2"}}));
  EXPECT_EQ(r.value().t_us, std::optional<std::int64_t>(-1));
  EXPECT_EQ(encode(r.value()),
            "{\"plants\":[\"rotary-1\",\"mass_2\"],\"state\":\"online\","
            "\"t_us\":-1,\"v\":1,\"version\":\"0.1.0 \xc3\xa9\"}");

  const auto offline = decode_status(R"({"v":1,"state":"offline"})");
  ASSERT_TRUE(offline.ok());
  EXPECT_EQ(offline.value().state, Status::State::kOffline);
  EXPECT_FALSE(offline.value().plants.has_value());
  EXPECT_EQ(encode(offline.value()), R"({"state":"offline","v":1})");
  const auto empty_list = decode_status(R"({"v":1,"state":"online","plants":[]})");
  ASSERT_TRUE(empty_list.ok());
  ASSERT_TRUE(empty_list.value().plants.has_value());
  EXPECT_TRUE(empty_list.value().plants->empty());
}

TEST(ProtoCodecRoundTrip, MinusZeroIsTheIntegerZero) {
  // Found by the schema agreement check: "-0" is a JSON integer equal to 0.
  const auto r = decode_meas(R"({"v":1,"seq":-0,"ticks":-0,"y":[1],"ch":-0})", kOneByOne);
  ASSERT_TRUE(r.ok()) << to_string(r.error());
  EXPECT_EQ(r.value().seq, 0u);
  EXPECT_EQ(r.value().ticks, std::optional<std::uint32_t>(0u));
}

TEST(ProtoCodecRoundTrip, WhitespaceAroundTheObjectIsAllowed) {
  EXPECT_TRUE(decode_status(" \n\t{\"v\":1,\"state\":\"online\"}\r\n ").ok());
}

// ---------------------------------------------------------------------------------------------
// Rejections. One table; each row names the reason and field it must produce.

enum class Kind { kMeas, kCmd, kTarget, kState, kStatus };

struct BadCase {
  const char* name;
  Kind kind;
  std::string payload;
  Reject reason;
  const char* field;
};

DecodeError decode_error(Kind kind, const std::string& payload, const Limits& limits) {
  switch (kind) {
    case Kind::kMeas: {
      auto r = decode_meas(payload, limits);
      return r.ok() ? DecodeError{} : r.error();
    }
    case Kind::kCmd: {
      auto r = decode_cmd(payload, limits);
      return r.ok() ? DecodeError{} : r.error();
    }
    case Kind::kTarget: {
      auto r = decode_target(payload, limits);
      return r.ok() ? DecodeError{} : r.error();
    }
    case Kind::kState: {
      auto r = decode_state(payload, limits);
      return r.ok() ? DecodeError{} : r.error();
    }
    case Kind::kStatus: {
      auto r = decode_status(payload, limits);
      return r.ok() ? DecodeError{} : r.error();
    }
  }
  return {};
}

bool accepted(Kind kind, const std::string& payload, const Limits& limits) {
  switch (kind) {
    case Kind::kMeas:
      return decode_meas(payload, limits).ok();
    case Kind::kCmd:
      return decode_cmd(payload, limits).ok();
    case Kind::kTarget:
      return decode_target(payload, limits).ok();
    case Kind::kState:
      return decode_state(payload, limits).ok();
    case Kind::kStatus:
      return decode_status(payload, limits).ok();
  }
  return false;
}

const std::string kCmdHead =
    R"({"v":1,"seq":1,"in_reply_to":1,"t_us":0,"apply_at_us":0,"valid_us":1,)";
const std::string kStateHead =
    R"({"v":1,"t_us":0,"plant_t_us":0,"x_hat":[1],"d_hat":[],"T_s":0,"eig_ctl":[],)"
    R"("delay_s":null,)";

std::vector<BadCase> bad_cases() {
  return {
      {"too_large", Kind::kStatus, R"({"v":1,"state":"online"})" + std::string(4096, ' '),
       Reject::kTooLarge, ""},
      {"malformed", Kind::kMeas, R"({"v":1,"seq":1,)", Reject::kMalformedJson, ""},
      {"empty", Kind::kMeas, "", Reject::kMalformedJson, ""},
      {"trailing_garbage", Kind::kStatus, R"({"v":1,"state":"online"} x)", Reject::kMalformedJson,
       ""},
      {"two_objects", Kind::kStatus, R"({"v":1,"state":"online"}{})", Reject::kMalformedJson, ""},
      {"nan_literal", Kind::kMeas, R"({"v":1,"seq":1,"t_us":0,"y":[NaN]})", Reject::kMalformedJson,
       ""},
      {"infinity_literal", Kind::kTarget, R"({"v":1,"r":Infinity})", Reject::kMalformedJson, ""},
      {"single_quotes", Kind::kTarget, R"({'v':1,'r':1})", Reject::kMalformedJson, ""},
      {"comment", Kind::kTarget, R"({"v":1,/* c */"r":1})", Reject::kMalformedJson, ""},
      {"invalid_utf8", Kind::kStatus, "{\"v\":1,\"state\":\"online\",\"version\":\"\xff\"}",
       Reject::kMalformedJson, ""},
      {"lone_surrogate", Kind::kStatus, R"({"v":1,"state":"online","version":"\ud800"})",
       Reject::kMalformedJson, ""},
      {"duplicate_key", Kind::kMeas, R"({"v":1,"seq":1,"seq":2,"t_us":0,"y":[1]})",
       Reject::kMalformedJson, "seq"},
      {"duplicate_nested_key", Kind::kMeas,
       R"({"v":1,"seq":1,"t_us":0,"y":[1],"applied":{"seq":1,"t_us":1,"t_us":2}})",
       Reject::kMalformedJson, "applied.t_us"},
      {"too_deep", Kind::kTarget,
       R"({"v":1,"r":1,"x":)" + std::string(100, '[') + std::string(100, ']') + "}",
       Reject::kMalformedJson, ""},
      {"array", Kind::kMeas, "[1,2]", Reject::kNotObject, ""},
      {"number", Kind::kMeas, "1", Reject::kNotObject, ""},
      {"null", Kind::kStatus, "null", Reject::kNotObject, ""},
      {"string", Kind::kStatus, R"("online")", Reject::kNotObject, ""},
      {"version_2", Kind::kMeas, R"({"v":2,"seq":1,"t_us":0,"y":[1]})", Reject::kWrongVersion, "v"},
      {"version_0", Kind::kTarget, R"({"v":0,"r":1})", Reject::kWrongVersion, "v"},
      {"version_negative", Kind::kTarget, R"({"v":-1,"r":1})", Reject::kWrongVersion, "v"},
      {"version_huge", Kind::kTarget, R"({"v":18446744073709551615,"r":1})", Reject::kWrongVersion,
       "v"},
      {"version_2_before_unknown_fields", Kind::kStatus, R"({"v":2,"state":"up","new":1})",
       Reject::kWrongVersion, "v"},
      {"version_float", Kind::kTarget, R"({"v":1.0,"r":1})", Reject::kWrongType, "v"},
      {"version_string", Kind::kTarget, R"({"v":"1","r":1})", Reject::kWrongType, "v"},
      {"version_missing", Kind::kTarget, R"({"r":1})", Reject::kMissingField, "v"},
      {"meas_seq_missing", Kind::kMeas, R"({"v":1,"t_us":0,"y":[1]})", Reject::kMissingField,
       "seq"},
      {"meas_no_stamp", Kind::kMeas, R"({"v":1,"seq":1,"y":[1]})", Reject::kMissingField, "t_us"},
      {"meas_y_missing", Kind::kMeas, R"({"v":1,"seq":1,"t_us":0})", Reject::kMissingField, "y"},
      {"applied_seq_missing", Kind::kMeas,
       R"({"v":1,"seq":1,"t_us":0,"y":[1],"applied":{"t_us":1}})", Reject::kMissingField,
       "applied.seq"},
      {"horizon_u_missing", Kind::kCmd, kCmdHead + R"("u":[1],"horizon":{"dt_us":1}})",
       Reject::kMissingField, "horizon.u"},
      {"cmd_valid_us_missing", Kind::kCmd,
       R"({"v":1,"seq":1,"in_reply_to":1,"t_us":0,"apply_at_us":0,"u":[1]})", Reject::kMissingField,
       "valid_us"},
      {"state_delay_missing", Kind::kState,
       R"({"v":1,"t_us":0,"plant_t_us":0,"x_hat":[1],"d_hat":[],"T_s":0,"eig_obs":[],)"
       R"("eig_ctl":[],"counters":{}})",
       Reject::kMissingField, "delay_s"},
      {"status_state_missing", Kind::kStatus, R"({"v":1})", Reject::kMissingField, "state"},
      {"meas_unknown", Kind::kMeas, R"({"v":1,"seq":1,"t_us":0,"y":[1],"z":1})",
       Reject::kUnknownField, "z"},
      {"applied_unknown", Kind::kMeas,
       R"({"v":1,"seq":1,"t_us":0,"y":[1],"applied":{"seq":1,"t_us":1,"x":0}})",
       Reject::kUnknownField, "applied.x"},
      {"horizon_unknown", Kind::kCmd,
       kCmdHead + R"("u":[1],"horizon":{"dt_us":1,"u":[[1]],"k":2}})", Reject::kUnknownField,
       "horizon.k"},
      {"limits_unknown", Kind::kTarget, R"({"v":1,"r":1,"limits":{"j_max":1}})",
       Reject::kUnknownField, "limits.j_max"},
      {"unknown_before_missing", Kind::kStatus, R"({"v":1,"State":"online"})",
       Reject::kUnknownField, "State"},
      {"seq_float", Kind::kMeas, R"({"v":1,"seq":1.0,"t_us":0,"y":[1]})", Reject::kWrongType,
       "seq"},
      {"seq_exponent", Kind::kMeas, R"({"v":1,"seq":1e0,"t_us":0,"y":[1]})", Reject::kWrongType,
       "seq"},
      {"seq_fraction", Kind::kMeas, R"({"v":1,"seq":1.5,"t_us":0,"y":[1]})", Reject::kWrongType,
       "seq"},
      {"seq_bool", Kind::kMeas, R"({"v":1,"seq":true,"t_us":0,"y":[1]})", Reject::kWrongType,
       "seq"},
      {"seq_string", Kind::kMeas, R"({"v":1,"seq":"1","t_us":0,"y":[1]})", Reject::kWrongType,
       "seq"},
      {"y_bool_element", Kind::kMeas, R"({"v":1,"seq":1,"t_us":0,"y":[true]})", Reject::kWrongType,
       "y[0]"},
      {"y_null_element", Kind::kMeas, R"({"v":1,"seq":1,"t_us":0,"y":[null]})", Reject::kWrongType,
       "y[0]"},
      {"y_scalar", Kind::kMeas, R"({"v":1,"seq":1,"t_us":0,"y":1})", Reject::kWrongType, "y"},
      {"applied_not_object", Kind::kMeas, R"({"v":1,"seq":1,"t_us":0,"y":[1],"applied":[1,2]})",
       Reject::kWrongType, "applied"},
      {"applied_t_us_float", Kind::kMeas,
       R"({"v":1,"seq":1,"t_us":0,"y":[1],"applied":{"seq":1,"t_us":2.0}})", Reject::kWrongType,
       "applied.t_us"},
      {"horizon_element_string", Kind::kCmd,
       kCmdHead + R"("u":[1],"horizon":{"dt_us":1,"u":[[1],["x"]]}})", Reject::kWrongType,
       "horizon.u[1][0]"},
      {"mode_number", Kind::kTarget, R"({"v":1,"r":1,"mode":1})", Reject::kWrongType, "mode"},
      {"r_string", Kind::kTarget, R"({"v":1,"r":"1"})", Reject::kWrongType, "r"},
      {"delay_bool", Kind::kState,
       R"({"v":1,"t_us":0,"plant_t_us":0,"x_hat":[1],"d_hat":[],"T_s":0,"eig_obs":[],)"
       R"("eig_ctl":[],"delay_s":false,"counters":{}})",
       Reject::kWrongType, "delay_s"},
      {"r_ref_string", Kind::kState, kStateHead + R"("eig_obs":[],"counters":{},"r_ref":[1,"2"]})",
       Reject::kWrongType, "r_ref[1]"},
      {"r_ref_null_element", Kind::kState,
       kStateHead + R"("eig_obs":[],"counters":{},"r_ref":[null]})", Reject::kWrongType,
       "r_ref[0]"},
      {"r_ref_scalar", Kind::kState, kStateHead + R"("eig_obs":[],"counters":{},"r_ref":1.5})",
       Reject::kWrongType, "r_ref"},
      {"r_ref_null", Kind::kState, kStateHead + R"("eig_obs":[],"counters":{},"r_ref":null})",
       Reject::kWrongType, "r_ref"},
      {"r_ref_overflow", Kind::kState,
       kStateHead + R"("eig_obs":[],"counters":{},"r_ref":[-1e999]})", Reject::kNonFinite,
       "r_ref[0]"},
      {"r_ref_empty", Kind::kState, kStateHead + R"("eig_obs":[],"counters":{},"r_ref":[]})",
       Reject::kWrongSize, "r_ref"},
      {"counter_float", Kind::kState, kStateHead + R"("eig_obs":[],"counters":{"received":1.0}})",
       Reject::kWrongType, "counters.received"},
      {"version_text_number", Kind::kStatus, R"({"v":1,"state":"online","version":1})",
       Reject::kWrongType, "version"},
      {"plants_not_strings", Kind::kStatus, R"({"v":1,"state":"online","plants":[1]})",
       Reject::kWrongType, "plants[0]"},
      {"y_overflow", Kind::kMeas, R"({"v":1,"seq":1,"t_us":0,"y":[1e999]})", Reject::kNonFinite,
       "y[0]"},
      {"y_negative_overflow", Kind::kMeas, R"({"v":1,"seq":1,"t_us":0,"y":[-1e999]})",
       Reject::kNonFinite, "y[0]"},
      {"y_huge_integer_literal", Kind::kMeas,
       R"({"v":1,"seq":1,"t_us":0,"y":[1)" + std::string(400, '0') + "]}", Reject::kNonFinite,
       "y[0]"},
      {"r_overflow", Kind::kTarget, R"({"v":1,"r":1e999})", Reject::kNonFinite, "r"},
      {"seq_overflow", Kind::kMeas, R"({"v":1,"seq":1e999,"t_us":0,"y":[1]})", Reject::kNonFinite,
       "seq"},
      {"u_overflow", Kind::kCmd, kCmdHead + R"("u":[-1e400]})", Reject::kNonFinite, "u[0]"},
      {"eig_overflow", Kind::kState, kStateHead + R"("eig_obs":[[1,1e999]],"counters":{}})",
       Reject::kNonFinite, "eig_obs[0][1]"},
      {"seq_negative", Kind::kMeas, R"({"v":1,"seq":-1,"t_us":0,"y":[1]})", Reject::kOutOfRange,
       "seq"},
      {"seq_2_to_64", Kind::kMeas, R"({"v":1,"seq":18446744073709551616,"t_us":0,"y":[1]})",
       Reject::kOutOfRange, "seq"},
      {"t_us_negative", Kind::kMeas, R"({"v":1,"seq":1,"t_us":-1,"y":[1]})", Reject::kOutOfRange,
       "t_us"},
      {"t_us_2_to_63", Kind::kMeas, R"({"v":1,"seq":1,"t_us":9223372036854775808,"y":[1]})",
       Reject::kOutOfRange, "t_us"},
      {"ticks_2_to_32", Kind::kMeas, R"({"v":1,"seq":1,"ticks":4294967296,"y":[1]})",
       Reject::kOutOfRange, "ticks"},
      {"ch_16", Kind::kMeas, R"({"v":1,"seq":1,"t_us":0,"y":[1],"ch":16})", Reject::kOutOfRange,
       "ch"},
      {"applied_t_us_negative", Kind::kMeas,
       R"({"v":1,"seq":1,"t_us":0,"y":[1],"applied":{"seq":1,"t_us":-3}})", Reject::kOutOfRange,
       "applied.t_us"},
      {"apply_at_negative", Kind::kCmd,
       R"({"v":1,"seq":1,"in_reply_to":1,"t_us":0,"apply_at_us":-1,"u":[1],"valid_us":1})",
       Reject::kOutOfRange, "apply_at_us"},
      {"valid_us_zero", Kind::kCmd,
       R"({"v":1,"seq":1,"in_reply_to":1,"t_us":0,"apply_at_us":0,"u":[1],"valid_us":0})",
       Reject::kOutOfRange, "valid_us"},
      {"dt_us_zero", Kind::kCmd, kCmdHead + R"("u":[1],"horizon":{"dt_us":0,"u":[[1]]}})",
       Reject::kOutOfRange, "horizon.dt_us"},
      {"mode_unknown", Kind::kTarget, R"({"v":1,"r":1,"mode":"torque"})", Reject::kOutOfRange,
       "mode"},
      {"v_max_zero", Kind::kTarget, R"({"v":1,"r":1,"limits":{"v_max":0}})", Reject::kOutOfRange,
       "limits.v_max"},
      {"a_max_negative", Kind::kTarget, R"({"v":1,"r":1,"limits":{"a_max":-2.5}})",
       Reject::kOutOfRange, "limits.a_max"},
      {"T_s_negative", Kind::kState,
       R"({"v":1,"t_us":0,"plant_t_us":0,"x_hat":[1],"d_hat":[],"T_s":-0.1,"eig_obs":[],)"
       R"("eig_ctl":[],"delay_s":null,"counters":{}})",
       Reject::kOutOfRange, "T_s"},
      {"counter_negative", Kind::kState, kStateHead + R"("eig_obs":[],"counters":{"a":-1}})",
       Reject::kOutOfRange, "counters.a"},
      {"state_name", Kind::kStatus, R"({"v":1,"state":"busy"})", Reject::kOutOfRange, "state"},
      {"plant_id_invalid", Kind::kStatus, R"({"v":1,"state":"online","plants":["ok","a b"]})",
       Reject::kOutOfRange, "plants[1]"},
      {"plant_id_too_long", Kind::kStatus,
       R"({"v":1,"state":"online","plants":[")" + std::string(65, 'a') + "\"]}",
       Reject::kOutOfRange, "plants[0]"},
      {"y_too_long", Kind::kMeas, R"({"v":1,"seq":1,"t_us":0,"y":[1,2]})", Reject::kWrongSize, "y"},
      {"y_empty", Kind::kMeas, R"({"v":1,"seq":1,"t_us":0,"y":[]})", Reject::kWrongSize, "y"},
      {"u_too_long", Kind::kCmd, kCmdHead + R"("u":[1,2]})", Reject::kWrongSize, "u"},
      {"horizon_empty", Kind::kCmd, kCmdHead + R"("u":[1],"horizon":{"dt_us":1,"u":[]}})",
       Reject::kWrongSize, "horizon.u"},
      {"horizon_inner_size", Kind::kCmd,
       kCmdHead + R"("u":[1],"horizon":{"dt_us":1,"u":[[1],[2],[3,4],[5]]}})", Reject::kWrongSize,
       "horizon.u[2]"},
      {"horizon_inner_empty", Kind::kCmd,
       kCmdHead + R"("u":[1],"horizon":{"dt_us":1,"u":[[1],[]]}})", Reject::kWrongSize,
       "horizon.u[1]"},
      {"x_hat_empty", Kind::kState,
       R"({"v":1,"t_us":0,"plant_t_us":0,"x_hat":[],"d_hat":[],"T_s":0,"eig_obs":[],)"
       R"("eig_ctl":[],"delay_s":null,"counters":{}})",
       Reject::kWrongSize, "x_hat"},
      {"eig_pair_of_three", Kind::kState,
       kStateHead + R"("eig_obs":[[1,0],[1,2,3]],"counters":{}})", Reject::kWrongSize,
       "eig_obs[1]"},
      {"both_stamps", Kind::kMeas, R"({"v":1,"seq":1,"t_us":0,"ticks":0,"y":[1]})",
       Reject::kConflictingFields, "ticks"},
  };
}

TEST(ProtoCodecReject, EachBadPayloadGivesItsReasonAndField) {
  for (const BadCase& c : bad_cases()) {
    SCOPED_TRACE(c.name);
    const DecodeError e = decode_error(c.kind, c.payload, kOneByOne);
    EXPECT_FALSE(accepted(c.kind, c.payload, kOneByOne));
    EXPECT_EQ(to_string(e.reason), std::string(to_string(c.reason))) << to_string(e);
    EXPECT_EQ(e.field, c.field) << to_string(e);
    EXPECT_FALSE(e.detail.empty());
    EXPECT_TRUE(printable_ascii(e.field)) << e.field;
    EXPECT_TRUE(printable_ascii(e.detail)) << e.detail;
  }
}

TEST(ProtoCodecReject, TheTableCoversEveryReason) {
  std::set<Reject> seen;
  for (const BadCase& c : bad_cases()) seen.insert(c.reason);
  for (const Reject r : kAllRejects) EXPECT_EQ(seen.count(r), 1u) << to_string(r);
}

TEST(ProtoCodecReject, ReasonNamesAreStableAndDistinct) {
  const std::vector<std::string> expected = {"too_large",     "malformed_json",    "not_object",
                                             "wrong_version", "missing_field",     "unknown_field",
                                             "wrong_type",    "non_finite",        "out_of_range",
                                             "wrong_size",    "conflicting_fields"};
  ASSERT_EQ(kAllRejects.size(), expected.size());
  for (std::size_t i = 0; i < expected.size(); ++i) {
    EXPECT_EQ(to_string(kAllRejects[i]), expected[i]);
  }
}

TEST(ProtoCodecReject, DetailNamesTheOffendingValue) {
  const auto r = decode_meas(R"({"v":1,"seq":1,"t_us":-42,"y":[1]})", kOneByOne);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.error().detail.find("-42"), std::string::npos) << r.error().detail;
  const auto f = decode_meas(R"({"v":1,"seq":3.0,"t_us":1,"y":[1]})", kOneByOne);
  ASSERT_FALSE(f.ok());
  EXPECT_NE(f.error().detail.find("3.0"), std::string::npos) << f.error().detail;
  const auto s = decode_meas(R"({"v":1,"seq":1,"t_us":1,"y":[1,2,3]})", kOneByOne);
  ASSERT_FALSE(s.ok());
  EXPECT_EQ(s.error().detail, "y has 3 elements, expected 1");
  EXPECT_EQ(to_string(s.error()), "wrong_size at y: y has 3 elements, expected 1");
}

TEST(ProtoCodecReject, PayloadSizeLimitIsInclusive) {
  const std::string body = R"({"v":1,"state":"online"})";
  const std::string at_limit = body + std::string(4096 - body.size(), ' ');
  ASSERT_EQ(at_limit.size(), 4096u);
  EXPECT_TRUE(decode_status(at_limit).ok());
  const auto over = decode_status(at_limit + " ");
  ASSERT_FALSE(over.ok());
  EXPECT_EQ(over.error().reason, Reject::kTooLarge);
  EXPECT_EQ(over.error().detail, "payload of 4097 bytes exceeds the limit of 4096");

  Limits small;
  small.max_payload_bytes = body.size() - 1;
  EXPECT_EQ(decode_status(body, small).error().reason, Reject::kTooLarge);
}

TEST(ProtoCodecReject, TooLargeIsCheckedBeforeParsing) {
  // Garbage that would be malformed JSON is reported as too large: nothing was parsed.
  const std::string garbage(5000, '{');
  EXPECT_EQ(decode_meas(garbage, kOneByOne).error().reason, Reject::kTooLarge);
}

TEST(ProtoCodecReject, HorizonLengthFollowsLimits) {
  Limits limits = plant_limits(1, 1);
  limits.max_horizon = 3;
  const auto horizon = [](int n) {
    std::string u;
    for (int i = 0; i < n; ++i) u += (i ? ",[" : "[") + std::to_string(i) + "]";
    return R"({"v":1,"seq":1,"in_reply_to":1,"t_us":0,"apply_at_us":0,"valid_us":1,"u":[0],)"
           R"("horizon":{"dt_us":10,"u":[)" +
           u + "]}}";
  };
  EXPECT_TRUE(decode_cmd(horizon(3), limits).ok());
  const auto r = decode_cmd(horizon(4), limits);
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.error().reason, Reject::kWrongSize);
  EXPECT_EQ(r.error().field, "horizon.u");
  EXPECT_EQ(r.error().detail, "horizon.u has 4 elements, expected 1..3");
  // The default limit is 32, the loop core's capacity (control::kMaxHorizon).
  EXPECT_TRUE(decode_cmd(horizon(32), kOneByOne).ok());
  EXPECT_EQ(decode_cmd(horizon(33), kOneByOne).error().reason, Reject::kWrongSize);
}

TEST(ProtoCodecReject, VectorSizesFollowLimits) {
  const std::string meas = R"({"v":1,"seq":1,"t_us":0,"y":[1,2,3]})";
  EXPECT_TRUE(decode_meas(meas, plant_limits(3, 1)).ok());
  EXPECT_EQ(decode_meas(meas, plant_limits(2, 1)).error().reason, Reject::kWrongSize);
  EXPECT_EQ(decode_meas(meas, plant_limits(4, 1)).error().reason, Reject::kWrongSize);
  const std::string cmd =
      R"({"v":1,"seq":1,"in_reply_to":1,"t_us":0,"apply_at_us":0,"valid_us":1,"u":[1,2],)"
      R"("horizon":{"dt_us":1,"u":[[1,2],[3,4]]}})";
  EXPECT_TRUE(decode_cmd(cmd, plant_limits(1, 2)).ok());
  const auto r = decode_cmd(cmd, plant_limits(2, 1));
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.error().field, "u");
}

TEST(ProtoCodecReject, UntrustedTextInErrorsIsEscaped) {
  const std::string payload = "{\"v\":1,\"state\":\"online\",\"bad\\nkey\xc3\xa9\\u0000\":1}";
  const auto r = decode_status(payload);
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.error().reason, Reject::kUnknownField);
  EXPECT_EQ(r.error().field, "bad\\x0akey\\xc3\\xa9\\x00");
  EXPECT_TRUE(printable_ascii(r.error().detail)) << r.error().detail;

  const auto long_key =
      decode_status(R"({"v":1,"state":"online",")" + std::string(1000, 'k') + R"(":1})");
  ASSERT_FALSE(long_key.ok());
  EXPECT_LT(long_key.error().field.size(), 100u);
  EXPECT_LT(long_key.error().detail.size(), 300u);

  const auto bad_json = decode_status("{\"v\":1,\x01\xfe}");
  ASSERT_FALSE(bad_json.ok());
  EXPECT_EQ(bad_json.error().reason, Reject::kMalformedJson);
  EXPECT_TRUE(printable_ascii(bad_json.error().detail)) << bad_json.error().detail;
}

TEST(ProtoCodecReject, NeverThrowsOnHostileInput) {
  const std::vector<std::string> inputs = {
      std::string("\0", 1),
      std::string(4096, '['),
      std::string(2000, '[') + std::string(2000, ']'),
      "{\"v\":1,\"state\":\"online\",\"x\":" + std::string(60, '[') + std::string(60, ']') + "}",
      "{\"v\":1e999999999999}",
      "{\"v\":-0}",
      "{\"\":{\"\":{\"\":[]}}}",
      "\xef\xbb\xbf{\"v\":1,\"state\":\"online\"}",
  };
  for (const std::string& in : inputs) {
    EXPECT_NO_THROW({
      (void)decode_meas(in, kOneByOne);
      (void)decode_cmd(in, kOneByOne);
      (void)decode_target(in);
      (void)decode_state(in);
      (void)decode_status(in);
    });
  }
  // 60 levels of arrays inside an unknown field parse (depth limit 64), then fail as unknown.
  EXPECT_EQ(decode_status(inputs[3]).error().reason, Reject::kUnknownField);
}

TEST(ProtoCodecLimits, Validation) {
  std::string error;
  EXPECT_TRUE(Limits{}.is_valid(&error));
  Limits l;
  l.nu = 0;
  EXPECT_FALSE(l.is_valid(&error));
  EXPECT_EQ(error, "Limits.nu = 0 must be >= 1");
  EXPECT_FALSE(l.is_valid(nullptr));
}

TEST(ProtoCodecEncode, NegativeZeroAndIntegralDoublesStayNumbers) {
  Target t;
  t.r = -0.0;
  EXPECT_EQ(encode(t), R"({"r":-0.0,"v":1})");
  t.r = 1e20;
  const auto r = decode_target(encode(t));
  ASSERT_TRUE(r.ok()) << encode(t);
  EXPECT_EQ(r.value().r, 1e20);
}

TEST(ProtoCodecEncode, ViolatedPreconditionsGiveRejectedPayloadsNotCrashes) {
  Meas m;
  m.seq = 1;
  m.t_us = 1;
  m.ticks = 2;
  m.y = {std::numeric_limits<double>::quiet_NaN()};
  std::string text;
  ASSERT_NO_THROW(text = encode(m));
  EXPECT_FALSE(decode_meas(text, kOneByOne).ok());
  Status s;
  s.version = std::string("\xff");
  ASSERT_NO_THROW(text = encode(s));
  EXPECT_TRUE(decode_status(text).ok());  // replaced by U+FFFD: valid, though not equal
}

}  // namespace
}  // namespace aemc::proto

namespace aemc::proto {
namespace {

// ---------------------------------------------------------------------------------------------
// Checkpoint: round trip, canonical form and errors naming the field.

Checkpoint SampleCheckpoint() {
  Checkpoint c;
  c.t_us = -5;
  c.seq = 1765800000123456ULL;
  c.meas_seq = 412;
  c.shift_us = 250000;
  c.T_s = 0.04;
  Checkpoint::Entry e;
  e.t_us = 987670000;
  e.y = 4.98;
  e.x = {4.97, 1.0 / 3.0, -0.02};
  e.e = 0.01;
  e.T_s = 0.04;
  c.hist = {e, e};
  c.hist[1].t_us += 40000;
  c.hist[1].ch = 1;
  c.hist[1].e_ch = 1;
  c.hist[1].p = 0.5;
  c.ref.dt = {2, 28, 2};
  c.ref.acc = {0.5, 0, -0.5};
  c.ref.target = 30;
  c.ref.mode = Target::Mode::kVelocity;
  c.ref.v_max = 1;
  c.ref.a_max = 0.5;
  Checkpoint::Command k;
  k.seq = c.seq - 1;
  k.ref_us = 988500000;
  k.effect_us = 988510000;
  k.u = {0.3};
  k.valid_us = 1000000;
  k.on_arrival = true;
  k.state = Checkpoint::Command::State::kConfirmed;
  c.cmds = {k, k};
  c.cmds[1].seq = c.seq;
  c.cmds[1].state = Checkpoint::Command::State::kLost;
  c.cmds[1].horizon = Horizon{40000, {{1.5}, {-2.25}}};
  c.delay = Checkpoint::Delay{-6612345678, 6612760000, 830000};
  return c;
}

TEST(ProtoCodecRoundTrip, Checkpoint) {
  const Checkpoint c = SampleCheckpoint();
  const std::string p = encode(c);
  const auto r = decode_checkpoint(p, kOneByOne);
  ASSERT_TRUE(r.ok()) << to_string(r.error());
  EXPECT_EQ(r.value(), c);
  EXPECT_EQ(encode(r.value()), p);  // canonical
  Checkpoint bare = c;
  bare.delay.reset();
  bare.cmds.clear();
  const auto rb = decode_checkpoint(encode(bare), kOneByOne);
  ASSERT_TRUE(rb.ok());
  EXPECT_EQ(rb.value(), bare);
  EXPECT_EQ(encode(bare).find("delay"), std::string::npos);
}

TEST(ProtoCodecReject, CheckpointErrorsNameTheField) {
  const std::string good = encode(SampleCheckpoint());
  struct Case {
    std::string from, to;
    Reject reason;
    const char* field;
  };
  const std::vector<Case> cases = {
      {R"(,"seq":1765800000123456,"shift_us")", R"(,"seq":0,"shift_us")", Reject::kOutOfRange,
       "seq"},
      {R"("ch":1,)", R"("ch":16,)", Reject::kOutOfRange, "hist[1].ch"},
      {R"("x":[4.97,)", R"("x":["a",)", Reject::kWrongType, "hist[0].x[0]"},
      {R"("dt":[2.0,28.0,2.0])", R"("dt":[2.0,-28.0,2.0])", Reject::kOutOfRange, "ref.dt[1]"},
      {R"("dt":[2.0,28.0,2.0])", R"("dt":[2.0,28.0])", Reject::kWrongSize, "ref.dt"},
      {R"("mode":"velocity")", R"("mode":"sideways")", Reject::kOutOfRange, "ref.mode"},
      {R"("a_max":0.5)", R"("a_max":0)", Reject::kOutOfRange, "ref.a_max"},
      {R"("state":"lost")", R"("state":"gone")", Reject::kOutOfRange, "cmds[1].state"},
      {R"("on_arrival":true)", R"("on_arrival":1)", Reject::kWrongType, "cmds[0].on_arrival"},
      {R"("u":[0.3],"valid_us")", R"("u":[0.3,1.0],"valid_us")", Reject::kWrongSize, "cmds[0].u"},
      {R"("dt_us":40000)", R"("dt_us":0)", Reject::kOutOfRange, "cmds[1].horizon.dt_us"},
      {R"("loop_us":830000)", R"("loop_us":-1)", Reject::kOutOfRange, "delay.loop_us"},
      {R"("T_s":0.04,"cmds")", R"("T_s":-0.04,"cmds")", Reject::kOutOfRange, "T_s"},
      {R"("t_us":-5,)", R"("t_us":-5,"owner":"x",)", Reject::kUnknownField, "owner"},
  };
  for (const Case& c : cases) {
    const std::size_t at = good.find(c.from);
    ASSERT_NE(at, std::string::npos) << c.from << " in " << good;
    std::string bad = good;
    bad.replace(at, c.from.size(), c.to);
    const auto r = decode_checkpoint(bad, kOneByOne);
    ASSERT_FALSE(r.ok()) << c.to;
    EXPECT_EQ(r.error().reason, c.reason) << c.to << ": " << to_string(r.error());
    EXPECT_EQ(r.error().field, c.field) << c.to << ": " << to_string(r.error());
  }
  // Three history entries, and no history at all.
  const Checkpoint s = SampleCheckpoint();
  Checkpoint three = s;
  three.hist.push_back(s.hist[1]);
  EXPECT_EQ(decode_checkpoint(encode(three), kOneByOne).error().field, "hist");
  Checkpoint none = s;
  none.hist.clear();
  EXPECT_EQ(decode_checkpoint(encode(none), kOneByOne).error().reason, Reject::kWrongSize);
}

}  // namespace
}  // namespace aemc::proto
