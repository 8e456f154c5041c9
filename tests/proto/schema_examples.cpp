// Writes example payloads with the codec's verdict, for check_schemas.py to hold against the
// JSON Schema files: hand-written cases plus systematic mutations of valid messages.
//
// Usage: proto_schema_examples <output dir>. Writes <output dir>/examples.tsv, one example per
// line: schema, verdict (accept|reject), reason, field, name, payload as hex. Exits 1 if a
// hand-written case does not get the verdict written next to it.
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <functional>
#include <iostream>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "aemc/proto/codec.h"

namespace {

using aemc::proto::DecodeError;
using aemc::proto::Limits;
using aemc::proto::Reject;
using nlohmann::json;

// The plant the examples are decoded for. Sizes differ from 1 so a wrong-size vector is not
// mistaken for a scalar-like pair; the schemas allow any non-empty size.
Limits example_limits() {
  Limits l;
  l.ny = 2;
  l.nu = 2;
  return l;
}

struct Verdict {
  bool accepted = false;
  DecodeError error;
};

Verdict decode(const std::string& schema, const std::string& payload) {
  const Limits limits = example_limits();
  const auto verdict = [](const auto& result) {
    return result.ok() ? Verdict{true, {}} : Verdict{false, result.error()};
  };
  if (schema == "meas") return verdict(aemc::proto::decode_meas(payload, limits));
  if (schema == "cmd") return verdict(aemc::proto::decode_cmd(payload, limits));
  if (schema == "target") return verdict(aemc::proto::decode_target(payload, limits));
  if (schema == "state") return verdict(aemc::proto::decode_state(payload, limits));
  if (schema == "status") return verdict(aemc::proto::decode_status(payload, limits));
  if (schema == "checkpoint") return verdict(aemc::proto::decode_checkpoint(payload, limits));
  std::cerr << "unknown schema " << schema << "\n";
  std::exit(2);
}

// Vector sizes are per plant (Limits) and the horizon length per deployment: the schemas
// cannot know them, so a codec rejection for those reasons says nothing about the schemas.
bool size_dependent(const Verdict& v) {
  if (v.accepted) return false;
  if (v.error.reason == Reject::kTooLarge) return true;
  if (v.error.reason != Reject::kWrongSize) return false;
  const std::string& f = v.error.field;
  if (f.rfind("cmds[", 0) == 0) {  // a checkpoint's command: cmds[i].u, cmds[i].horizon.u
    const std::string rest = f.substr(f.find(']') + 1);
    return rest == ".u" || rest.rfind(".horizon.u", 0) == 0;
  }
  return f == "y" || f == "u" || f.rfind("horizon.u", 0) == 0;
}

std::string hex(const std::string& s) {
  static const char* digits = "0123456789abcdef";
  std::string out;
  for (const char c : s) {
    const auto u = static_cast<unsigned char>(c);
    out += digits[u >> 4];
    out += digits[u & 15];
  }
  return out;
}

class Writer {
 public:
  explicit Writer(const std::string& path) : out_(path) {}
  bool good() const { return out_.good(); }

  void add(const std::string& schema, const std::string& name, const std::string& payload) {
    const Verdict v = decode(schema, payload);
    if (size_dependent(v)) {
      ++skipped_;
      return;
    }
    out_ << schema << '\t' << (v.accepted ? "accept" : "reject") << '\t'
         << (v.accepted ? "-" : to_string(v.error.reason)) << '\t'
         << (v.accepted || v.error.field.empty() ? "-" : v.error.field) << '\t' << name << '\t'
         << hex(payload) << '\n';
    ++written_;
  }

  // A hand-written case: its verdict must be the one stated, and it is never skipped.
  void expect(const std::string& schema, bool accept, const std::string& name,
              const std::string& payload) {
    const Verdict v = decode(schema, payload);
    if (v.accepted != accept) {
      std::cerr << "hand-written case " << schema << "/" << name << " expected "
                << (accept ? "accept" : "reject") << ", codec says "
                << (v.accepted ? "accept" : to_string(v.error)) << "\n";
      ++failures_;
    }
    out_ << schema << '\t' << (v.accepted ? "accept" : "reject") << '\t'
         << (v.accepted ? "-" : to_string(v.error.reason)) << '\t'
         << (v.accepted || v.error.field.empty() ? "-" : v.error.field) << '\t' << name << '\t'
         << hex(payload) << '\n';
    ++written_;
  }

  int written() const { return written_; }
  int skipped() const { return skipped_; }
  int failures() const { return failures_; }

 private:
  std::ofstream out_;
  int written_ = 0;
  int skipped_ = 0;
  int failures_ = 0;
};

// Values substituted at every position of the valid messages. Strings starting with "@raw:"
// are placeholders for literals nlohmann cannot hold as a value (they are spliced into the
// text after dumping).
std::vector<json> substitutes() {
  std::vector<json> v;
  for (const char* text : {"null",
                           "true",
                           "false",
                           "0",
                           "1",
                           "-1",
                           "2",
                           "3",
                           "15",
                           "16",
                           "65535",
                           "4294967295",
                           "4294967296",
                           "9223372036854775807",
                           "9223372036854775808",
                           "18446744073709551615",
                           "-9223372036854775808",
                           "0.5",
                           "-0.5",
                           "1.5",
                           "0.0",
                           "-0.0",
                           "1.0",
                           "2.0",
                           "1e300",
                           "-1e300",
                           R"("x")",
                           R"("")",
                           R"("position")",
                           R"("velocity")",
                           R"("online")",
                           R"("offline")",
                           R"("p1")",
                           R"("bad id")",
                           "[]",
                           "[1]",
                           "[1,2]",
                           "[1,2,3]",
                           R"([0.5,"x"])",
                           "[null]",
                           "[true,1]",
                           "[[1,2]]",
                           "[[1,2],[3,4]]",
                           "[[1]]",
                           "[[]]",
                           "[[1,2,3]]",
                           "[[1,2],[3,1e300]]",
                           R"(["p1"])",
                           R"(["p1","x y"])",
                           R"(["a",1])",
                           "{}",
                           R"({"seq":1,"t_us":2})",
                           R"({"seq":1})",
                           R"({"dt_us":1,"u":[[1,2]]})",
                           R"({"v_max":1})",
                           R"({"a_max":0})",
                           R"({"received":1})",
                           R"({"a":-1})",
                           R"({"a":1.0})"}) {
    v.push_back(json::parse(text));
  }
  for (const char* raw : {"1e999", "-1e999", "1e0", "1E2", "-0", "18446744073709551616",
                          "-9223372036854775809", "100000000000000000000000", "1.0e1",
                          "1.7976931348623157e308", "1.7976931348623159e308", "5e-324", "2e-400"}) {
    v.push_back(std::string("@raw:") + raw);
  }
  return v;
}

std::string dump_with_raw(const json& j) {
  std::string s = j.dump();
  for (std::size_t pos = 0; (pos = s.find("\"@raw:", pos)) != std::string::npos;) {
    const std::size_t end = s.find('"', pos + 1);
    s.replace(pos, end - pos + 1, s.substr(pos + 6, end - pos - 6));
  }
  return s;
}

// Every position in j (members and elements, at any depth) as a JSON pointer.
void positions(const json& j, const json::json_pointer& at, std::vector<json::json_pointer>& out) {
  if (j.is_object()) {
    for (const auto& item : j.items()) {
      const json::json_pointer p = at / item.key();
      out.push_back(p);
      positions(item.value(), p, out);
    }
  } else if (j.is_array()) {
    for (std::size_t i = 0; i < j.size(); ++i) {
      const json::json_pointer p = at / i;
      out.push_back(p);
      positions(j[i], p, out);
    }
  }
}

void mutate(Writer& w, const std::string& schema, const std::string& base_name, const json& base) {
  w.expect(schema, true, base_name, base.dump());
  std::vector<json::json_pointer> where;
  positions(base, json::json_pointer(), where);
  const std::vector<json> values = substitutes();
  for (const auto& p : where) {
    for (const json& value : values) {
      json m = base;
      m[p] = value;
      w.add(schema, base_name + " set " + p.to_string() + "=" + dump_with_raw(value),
            dump_with_raw(m));
    }
    json removed = base;
    json& parent = removed[p.parent_pointer()];
    if (parent.is_object()) {
      parent.erase(p.back());
    } else {
      parent.erase(static_cast<std::size_t>(std::stoul(p.back())));
    }
    w.add(schema, base_name + " remove " + p.to_string(), removed.dump());
  }
  // An unknown member in every object.
  where.push_back(json::json_pointer());
  for (const auto& p : where) {
    json m = base;
    if (!m[p].is_object()) continue;
    m[p]["extra"] = 1;
    w.add(schema, base_name + " add " + p.to_string() + "/extra", m.dump());
  }
  // The whole payload replaced by a non-object.
  for (const json& value : values) {
    if (!value.is_object())
      w.add(schema, base_name + " whole=" + dump_with_raw(value), dump_with_raw(value));
  }
}

void hand_written(Writer& w) {
  const std::string meas = R"({"v":1,"seq":1,"t_us":0,"y":[1,2]})";
  w.expect("meas", true, "plain", meas);
  w.expect("meas", true, "whitespace", " \t\r\n" + meas + "\n");
  w.expect("meas", true, "utf8_bom", "\xef\xbb\xbf" + meas);
  w.expect("meas", false, "empty", "");
  w.expect("meas", false, "truncated", meas.substr(0, meas.size() - 1));
  w.expect("meas", false, "trailing_garbage", meas + "x");
  w.expect("meas", false, "two_objects", meas + meas);
  w.expect("meas", false, "duplicate_key", R"({"v":1,"seq":1,"seq":1,"t_us":0,"y":[1,2]})");
  w.expect("meas", false, "duplicate_nested_key",
           R"({"v":1,"seq":1,"t_us":0,"y":[1,2],"applied":{"seq":1,"seq":1,"t_us":0}})");
  w.expect("meas", false, "nan_literal", R"({"v":1,"seq":1,"t_us":0,"y":[NaN,1]})");
  w.expect("meas", false, "infinity_literal", R"({"v":1,"seq":1,"t_us":0,"y":[Infinity,1]})");
  w.expect("meas", false, "minus_infinity_literal",
           R"({"v":1,"seq":1,"t_us":0,"y":[-Infinity,1]})");
  w.expect("meas", false, "overflow", R"({"v":1,"seq":1,"t_us":0,"y":[1e999,1]})");
  w.expect("meas", false, "overflow_integer_literal",
           R"({"v":1,"seq":1,"t_us":0,"y":[1)" + std::string(400, '0') + ",1]}");
  w.expect("meas", false, "y_empty", R"({"v":1,"seq":1,"t_us":0,"y":[]})");
  w.expect("meas", false, "both_stamps", R"({"v":1,"seq":1,"t_us":0,"ticks":0,"y":[1,2]})");
  w.expect("meas", false, "no_stamp", R"({"v":1,"seq":1,"y":[1,2]})");
  w.expect("meas", false, "invalid_utf8_in_unknown_key",
           "{\"v\":1,\"seq\":1,\"t_us\":0,\"y\":[1,2],\"\xff\":1}");
  w.expect("meas", false, "leading_plus", R"({"v":1,"seq":+1,"t_us":0,"y":[1,2]})");
  w.expect("meas", false, "leading_zero", R"({"v":1,"seq":01,"t_us":0,"y":[1,2]})");
  w.expect("meas", false, "hex_number", R"({"v":1,"seq":0x1,"t_us":0,"y":[1,2]})");
  w.expect("meas", false, "bare_dot", R"({"v":1,"seq":1,"t_us":0,"y":[.5,1]})");
  w.expect("meas", false, "deep_nesting_in_unknown",
           R"({"v":1,"seq":1,"t_us":0,"y":[1,2],"x":)" + std::string(80, '[') +
               std::string(80, ']') + "}");
  w.expect("cmd", false, "horizon_empty",
           R"({"v":1,"seq":1,"in_reply_to":1,"t_us":0,"apply_at_us":0,"u":[1,2],"valid_us":1,)"
           R"("horizon":{"dt_us":1,"u":[]}})");
  w.expect("cmd", false, "horizon_entry_empty",
           R"({"v":1,"seq":1,"in_reply_to":1,"t_us":0,"apply_at_us":0,"u":[1,2],"valid_us":1,)"
           R"("horizon":{"dt_us":1,"u":[[]]}})");
  w.expect("status", true, "unicode_version", R"({"v":1,"state":"online","version":"\u00e9 ok"})");
  w.expect("status", true, "surrogate_pair",
           R"({"v":1,"state":"online","version":"\ud83d\ude00"})");
  w.expect("status", false, "lone_surrogate", R"({"v":1,"state":"online","version":"\ud800"})");
  w.expect("status", false, "control_char_in_string",
           "{\"v\":1,\"state\":\"online\",\"version\":\"a\x01\"}");
  w.expect("status", false, "invalid_utf8_in_string",
           "{\"v\":1,\"state\":\"online\",\"version\":\"\xc3\x28\"}");
  w.expect("status", false, "plant_id_too_long",
           R"({"v":1,"state":"online","plants":[")" + std::string(65, 'a') + "\"]}");
  w.expect("status", true, "plant_id_64",
           R"({"v":1,"state":"online","plants":[")" + std::string(64, 'a') + "\"]}");
  w.expect("status", false, "single_quotes", R"({'v':1,'state':'online'})");
  w.expect("status", false, "comment", R"({"v":1,/**/"state":"online"})");
  w.expect("target", false, "limits_zero", R"({"v":1,"r":1,"limits":{"v_max":0}})");
  w.expect("target", true, "r_integer", R"({"v":1,"r":-3})");
  w.expect("target", true, "r_per_axis", R"({"v":1,"r":[1.5,-0.5]})");
  w.expect("target", true, "r_three_axes", R"({"v":1,"r":[1,2,3]})");
  w.expect("target", false, "r_four_axes", R"({"v":1,"r":[1,2,3,4]})");
  w.expect("target", false, "r_empty_array", R"({"v":1,"r":[]})");
  w.expect("target", false, "r_array_string", R"({"v":1,"r":[1,"x"]})");
  w.expect("state", false, "eig_single",
           R"({"v":1,"t_us":0,"plant_t_us":0,"x_hat":[1],)"
           R"("d_hat":[],"T_s":0,"eig_obs":[[1]],"eig_ctl":[],)"
           R"("delay_s":null,"counters":{}})");
  const std::string state_head =
      R"({"v":1,"t_us":0,"plant_t_us":0,"x_hat":[1],"d_hat":[],"T_s":0,"eig_obs":[],)"
      R"("eig_ctl":[],"delay_s":null,"counters":{})";
  w.expect("state", true, "r_ref_absent", state_head + "}");
  w.expect("state", true, "r_ref_one", state_head + R"(,"r_ref":[-2.5]})");
  w.expect("state", true, "r_ref_two", state_head + R"(,"r_ref":[0,1e300]})");
  w.expect("state", false, "r_ref_empty", state_head + R"(,"r_ref":[]})");
  w.expect("state", false, "r_ref_null", state_head + R"(,"r_ref":null})");
  w.expect("state", false, "r_ref_scalar", state_head + R"(,"r_ref":1})");
  w.expect("state", false, "r_ref_string", state_head + R"(,"r_ref":["1"]})");
  w.expect("state", false, "r_ref_overflow", state_head + R"(,"r_ref":[1e999]})");
  const std::string ck_head =
      R"({"v":1,"t_us":0,"seq":1,"meas_seq":0,"shift_us":0,"T_s":0,)"
      R"("ref":{"t0_us":0,"p":0,"v":0,"a":0,"dt":[0,0,0],"acc":[0,0,0],"target":0,)"
      R"("mode":"position","v_max":1,"a_max":1},"cmds":[],)";
  const std::string entry = R"({"t_us":0,"ch":0,"y":0,"x":[0],"p":0,"e":0,"e_ch":0,"T_s":0})";
  w.expect("checkpoint", true, "hist_two", ck_head + R"("hist":[)" + entry + "," + entry + "]}");
  w.expect("checkpoint", false, "hist_three",
           ck_head + R"("hist":[)" + entry + "," + entry + "," + entry + "]}");
  w.expect("checkpoint", false, "hist_empty", ck_head + R"("hist":[]})");
  w.expect("checkpoint", false, "seq_zero",
           R"({"v":1,"t_us":0,"seq":0,"meas_seq":0,"shift_us":0,"T_s":0,"hist":[)" + entry +
               R"(],"ref":{"t0_us":0,"p":0,"v":0,"a":0,"dt":[0,0,0],"acc":[0,0,0],"target":0,)"
               R"("mode":"position","v_max":1,"a_max":1},"cmds":[]})");
  w.expect("checkpoint", false, "x_nine",
           ck_head + R"("hist":[{"t_us":0,"ch":0,"y":0,"x":[0,0,0,0,0,0,0,0,0],"p":0,"e":0,)"
                     R"("e_ch":0,"T_s":0}]})");
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 2) {
    std::cerr << "usage: " << argv[0] << " <output dir>\n";
    return 2;
  }
  Writer w(std::string(argv[1]) + "/examples.tsv");
  if (!w.good()) {
    std::cerr << "cannot write " << argv[1] << "/examples.tsv\n";
    return 2;
  }
  hand_written(w);
  const std::vector<std::pair<std::string, std::string>> bases = {
      {"meas", R"({"v":1,"seq":5,"t_us":1000,"y":[0.5,-1]})"},
      {"meas", R"({"v":1,"seq":5,"ticks":65535,"y":[1,2],"ch":3,"applied":{"seq":4,"t_us":900}})"},
      {"cmd", R"({"v":1,"seq":1,"in_reply_to":5,"t_us":-7,"apply_at_us":0,"u":[1,2],)"
              R"("valid_us":200000})"},
      {"cmd", R"({"v":1,"seq":1,"in_reply_to":5,"t_us":7,"apply_at_us":1000,"u":[1,2],)"
              R"("valid_us":1,"horizon":{"dt_us":40000,"u":[[1,2],[3,4]]}})"},
      {"target", R"({"v":1,"r":1.5})"},
      {"target", R"({"v":1,"r":-2,"mode":"velocity","limits":{"v_max":1,"a_max":2.5}})"},
      {"state", R"({"v":1,"t_us":5,"plant_t_us":4,"x_hat":[1,2],"d_hat":[0.1],"T_s":0.04,)"
                R"("eig_obs":[[0.9,0.1]],"eig_ctl":[[0.5,0]],"delay_s":0.83,)"
                R"("counters":{"received":3},"r_ref":[1.5]})"},
      {"state", R"({"v":1,"t_us":-5,"plant_t_us":0,"x_hat":[1],"d_hat":[],"T_s":0,)"
                R"("eig_obs":[],"eig_ctl":[],"delay_s":null,"counters":{}})"},
      {"status", R"({"v":1,"state":"offline"})"},
      {"checkpoint",
       R"({"v":1,"t_us":-3,"seq":7,"meas_seq":5,"shift_us":0,"T_s":0.04,)"
       R"("hist":[{"t_us":1000,"ch":0,"y":0.5,"x":[0.5,0.1,-0.2],"p":0,"e":0.01,"e_ch":0,)"
       R"("T_s":0.04},{"t_us":41000,"ch":1,"y":0.6,"x":[0.6,0.1,-0.2],"p":0.5,"e":-0.01,)"
       R"("e_ch":1,"T_s":0.04}],)"
       R"("ref":{"t0_us":0,"p":0,"v":0,"a":0,"dt":[1,2,1],"acc":[1,0,-1],"target":10,)"
       R"("mode":"position","v_max":1,"a_max":1},)"
       R"("cmds":[{"seq":6,"ref_us":900,"effect_us":950,"u":[1,2],"valid_us":1000000,)"
       R"("on_arrival":true,"state":"confirmed"},{"seq":7,"ref_us":1900,"effect_us":1900,)"
       R"("u":[1,2],"horizon":{"dt_us":40000,"u":[[1,2],[3,4]]},"valid_us":0,)"
       R"("on_arrival":false,"state":"planned"}],)"
       R"("delay":{"offset_us":-5,"uplink_us":12,"loop_us":830000}})"},
      {"checkpoint",
       R"({"v":1,"t_us":5,"seq":1,"meas_seq":0,"shift_us":-7,"T_s":0,)"
       R"("hist":[{"t_us":0,"ch":0,"y":0,"x":[0],"p":0,"e":0,"e_ch":0,"T_s":0}],)"
       R"("ref":{"t0_us":0,"p":0,"v":0,"a":0,"dt":[0,0,0],"acc":[0,0,0],"target":0,)"
       R"("mode":"velocity","v_max":1,"a_max":2},"cmds":[{"seq":1,"ref_us":0,"effect_us":0,)"
       R"("u":[0,0],"valid_us":1,"on_arrival":false,"state":"lost"}]})"},
      {"status", R"({"v":1,"state":"online","version":"0.1.0","plants":["p1","rotary-2"],)"
                 R"("t_us":3})"},
  };
  for (std::size_t i = 0; i < bases.size(); ++i) {
    const auto& [schema, text] = bases[i];
    mutate(w, schema, schema + "#" + std::to_string(i), json::parse(text));
  }
  std::cout << "wrote " << w.written() << " examples, skipped " << w.skipped()
            << " size-dependent ones\n";
  return w.failures() == 0 ? 0 : 1;
}
