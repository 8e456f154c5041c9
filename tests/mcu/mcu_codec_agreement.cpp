// The C99 codec (examples/mcu/aemc_mcu_codec.c) against the C++ codec (ctest label unit).
//
// 1. Every cmd example of the shared schema examples (tests/proto/schema_examples.cpp, the
//    proto_schema_examples program, run here: hand-written cases and every single mutation of
//    valid messages, with the C++ codec's verdict, for nu = ny = 2 and the default limits) must
//    get the same verdict and reason from the C99 decoder, and the same field unless the C99
//    decoder reports the payload as a whole (as python/aemc_plant's agreement test); for every
//    accepted one the decoded fields must equal the C++ codec's (integers exactly, numbers as
//    below); so must every prefix of every cmd example (payloads cut short), each decoded from
//    a buffer of exactly its size (the sanitizer build links a sanitized codec).
// 2. Commands the C++ encoder writes (random seqs, times, values of every magnitude, horizons)
//    decode to the values encoded.
// 3. Measurements the C99 encoder writes (the accepted meas examples' fields, and random values
//    of every magnitude) decode with the C++ codec to the values encoded.
// Numbers: the C99 conversions are exact for integers and for decimals of up to 15 significant
// digits with exponents within +-22 (the examples' values; checked exactly); other doubles
// (the 17-digit shortest forms the C++ encoder writes, 1e300, subnormals) may be off by a few
// units in the last place: checked to kMaxUlps, and the largest difference seen is printed.
//
// Usage: mcu_codec_agreement <proto_schema_examples> <work dir>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <iostream>
#include <limits>
#include <map>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "aemc/proto/codec.h"
#include "aemc_mcu_codec.h"

namespace {

constexpr std::uint64_t kMaxUlps = 8;  // 4 seen on these values (the printed largest)

std::uint64_t Ulps(double a, double b) {
  if (a == b) return 0;
  if (std::isnan(a) || std::isnan(b) || std::signbit(a) != std::signbit(b)) {
    return std::numeric_limits<std::uint64_t>::max();
  }
  std::int64_t x = 0, y = 0;
  std::memcpy(&x, &a, sizeof x);
  std::memcpy(&y, &b, sizeof y);
  return static_cast<std::uint64_t>(x > y ? x - y : y - x);
}

struct Tally {
  std::uint64_t worst_ulps = 0;
  std::size_t values = 0, exact = 0, failures = 0;
  void Value(double got, double want, const std::string& what, bool must_be_exact) {
    const std::uint64_t u = Ulps(got, want);
    ++values;
    if (u == 0) ++exact;
    if (u > worst_ulps) worst_ulps = u;
    if (u > (must_be_exact ? 0 : kMaxUlps)) {
      if (failures++ < 20) {
        std::printf("DIFFER %s: got %.17g, want %.17g (%llu ulps)\n", what.c_str(), got, want,
                    static_cast<unsigned long long>(u));
      }
    }
  }
  void Check(bool ok, const std::string& what) {
    if (!ok && failures++ < 20) std::printf("DIFFER %s\n", what.c_str());
  }
};

std::string Unhex(const std::string& h) {
  std::string out;
  for (std::size_t i = 0; i + 1 < h.size(); i += 2) {
    out += static_cast<char>(std::stoi(h.substr(i, 2), nullptr, 16));
  }
  return out;
}

// Whether the decimal text of every number in the payload is short enough for the exact path
// (<= 15 significant digits, exponent within +-22): then the values must be equal.
bool SimpleNumbers(const std::string& payload) {
  std::size_t i = 0;
  while (i < payload.size()) {
    const char ch = payload[i];
    if (ch == '"') {  // skip strings
      for (++i; i < payload.size() && payload[i] != '"'; ++i) {
        if (payload[i] == '\\') ++i;
      }
      ++i;
      continue;
    }
    if (ch == '-' || (ch >= '0' && ch <= '9')) {
      std::size_t digits = 0, j = i;
      long exp = 0;
      bool leading = true;
      for (; j < payload.size() && std::strchr("-+.eE0123456789", payload[j]); ++j) {
        const char d = payload[j];
        if (d == 'e' || d == 'E') {
          exp = std::strtol(payload.c_str() + j + 1, nullptr, 10);
          break;
        }
        if (d >= '0' && d <= '9') {
          if (d != '0') leading = false;
          if (!leading) ++digits;
        }
      }
      if (digits > 15 || exp > 22 || exp < -22) return false;
      while (j < payload.size() && std::strchr("-+.eE0123456789", payload[j])) ++j;
      i = j;
      continue;
    }
    ++i;
  }
  return true;
}

aemc_mcu_config Config() {
  aemc_mcu_config c;
  aemc_mcu_config_defaults(&c, 2);  // example_limits(): nu = ny = 2, max_horizon 32
  c.max_horizon = 32;
  return c;
}

void CompareCmd(const aemc_mcu_cmd& g, const aemc::proto::Cmd& w, const std::string& name,
                bool exact, Tally* t) {
  t->Check(g.seq == w.seq, name + " seq");
  t->Check(g.apply_at_us == w.apply_at_us, name + " apply_at_us");
  t->Check(g.valid_us == w.valid_us, name + " valid_us");
  t->Check(g.nu == w.u.size(), name + " nu");
  for (std::size_t j = 0; j < w.u.size() && j < g.nu; ++j) {
    t->Value(g.u[j], w.u[j], name + " u[" + std::to_string(j) + "]", exact);
  }
  const std::size_t h = w.horizon ? w.horizon->u.size() : 0;
  t->Check(g.horizon_len == h, name + " horizon length");
  if (w.horizon && g.horizon_len == h) {
    t->Check(g.horizon_dt_us == w.horizon->dt_us, name + " horizon.dt_us");
    for (std::size_t k = 0; k < h; ++k) {
      for (std::size_t j = 0; j < g.nu; ++j) {
        t->Value(g.horizon[k * g.nu + j], w.horizon->u[k][j],
                 name + " horizon.u[" + std::to_string(k) + "][" + std::to_string(j) + "]", exact);
      }
    }
  }
}

// Part 1: the schema examples.
int SchemaExamples(const std::string& exe, const std::string& work, Tally* t) {
  const std::string command = "'" + exe + "' '" + work + "' > '" + work + "/generator.log' 2>&1";
  std::system(("mkdir -p '" + work + "'").c_str());
  if (std::system(command.c_str()) != 0) {
    std::printf("FAIL: %s\n", command.c_str());
    return -1;
  }
  std::ifstream in(work + "/examples.tsv");
  aemc::proto::Limits limits;
  limits.nu = limits.ny = 2;
  const aemc_mcu_config config = Config();
  std::map<std::string, int> counts;
  std::string line;
  std::size_t line_no = 0, meas_encoded = 0;
  while (std::getline(in, line)) {
    ++line_no;
    std::vector<std::string> cols;
    std::stringstream ss(line);
    for (std::string col; std::getline(ss, col, '\t');) cols.push_back(col);
    if (cols.size() != 6) continue;
    const std::string& schema = cols[0];
    const std::string payload = Unhex(cols[5]);
    const std::string name =
        "line " + std::to_string(line_no) + " " + schema + " [" + cols[4] + "]";
    if (schema == "meas" && cols[1] == "accept") {
      ++counts["other"];
      // Part 3 on the examples: the accepted meas re-encoded by the C99 encoder.
      auto r = aemc::proto::decode_meas(payload, limits);
      if (!r.ok() || !r.value().t_us) continue;  // ticks: the C99 encoder writes t_us only
      const aemc::proto::Meas& m = r.value();
      aemc_mcu_meas_header h{m.seq, *m.t_us, m.applied ? 1 : 0, m.applied ? m.applied->seq : 0,
                             m.applied ? m.applied->t_us : 0};
      char buf[512];
      const std::size_t n = aemc_mcu_encode_meas(&h, m.y.data(), m.y.size(), m.ch, buf, sizeof buf);
      auto back = aemc::proto::decode_meas(std::string_view(buf, n), limits);
      t->Check(n > 0 && back.ok(), name + " re-encoded: " + std::string(buf, n));
      if (back.ok()) {
        const aemc::proto::Meas& b = back.value();
        t->Check(b.seq == m.seq && b.t_us == m.t_us && b.ch == m.ch &&
                     b.applied.has_value() == m.applied.has_value() &&
                     (!m.applied ||
                      (b.applied->seq == m.applied->seq && b.applied->t_us == m.applied->t_us)),
                 name + " re-encoded fields: " + std::string(buf, n));
        for (std::size_t k = 0; k < m.y.size(); ++k) {
          t->Value(b.y[k], m.y[k], name + " re-encoded y", false);
        }
        ++meas_encoded;
      }
      continue;
    }
    if (schema != "cmd") {
      // The JSON text rules are the same for every message and checked first: an example of
      // any other message refused for its text (size, JSON, not an object) must be refused by
      // the cmd decoder for the same reason, and one that passed them must pass them here.
      const bool text_reason =
          cols[1] == "reject" && (cols[2] == "too_large" || cols[2] == "malformed_json" ||
                                  cols[2] == "non_finite" || cols[2] == "not_object");
      aemc_mcu_cmd unused;
      const aemc_mcu_reject r =
          aemc_mcu_decode_cmd(payload.data(), payload.size(), &config, &unused, nullptr);
      const bool mine_text = r == AEMC_MCU_TOO_LARGE || r == AEMC_MCU_MALFORMED_JSON ||
                             r == AEMC_MCU_NON_FINITE || r == AEMC_MCU_NOT_OBJECT;
      ++counts[text_reason ? "text" : "other"];
      t->Check(text_reason ? std::string(aemc_mcu_reject_name(r)) == cols[2] : !mine_text,
               name + " text rules: C++ " + cols[1] + " " + cols[2] + ", C99 " +
                   aemc_mcu_reject_name(r) + ": " + payload.substr(0, 120));
      continue;
    }
    aemc_mcu_cmd got;
    aemc_mcu_decode_error err;
    const aemc_mcu_reject r =
        aemc_mcu_decode_cmd(payload.data(), payload.size(), &config, &got, &err);
    ++counts[cols[1]];
    const std::string mine = r == AEMC_MCU_DECODED ? "accept" : aemc_mcu_reject_name(r);
    const std::string want = cols[1] == "accept" ? "accept" : cols[2];
    const std::string want_field = cols[3] == "-" ? "" : cols[3];
    if (mine != want ||
        (r != AEMC_MCU_DECODED && err.field[0] != '\0' && want_field != err.field)) {
      if (t->failures++ < 40) {
        std::printf("DIFFER %s %s\n  C++: %s %s\n  C99: %s %s\n", name.c_str(),
                    payload.substr(0, 160).c_str(), want.c_str(), want_field.c_str(), mine.c_str(),
                    err.field);
      }
      continue;
    }
    if (r == AEMC_MCU_DECODED) {
      auto w = aemc::proto::decode_cmd(payload, limits);
      CompareCmd(got, w.value(), name, SimpleNumbers(payload), t);
    }
    // Every prefix (a payload cut short), each in a buffer of exactly its size so that the
    // sanitizer build sees any read past the end: the same verdict and reason as the C++.
    for (std::size_t cut = 0; cut < payload.size(); ++cut) {
      std::vector<char> exact(payload.begin(), payload.begin() + static_cast<std::ptrdiff_t>(cut));
      const aemc_mcu_reject rp = aemc_mcu_decode_cmd(exact.data(), cut, &config, &got, nullptr);
      const auto wp = aemc::proto::decode_cmd(std::string_view(exact.data(), cut), limits);
      const std::string want_p = wp.ok() ? "decoded" : to_string(wp.error().reason);
      ++counts["prefix"];
      t->Check(want_p == aemc_mcu_reject_name(rp), name + " cut at " + std::to_string(cut) +
                                                       ": C++ " + want_p + ", C99 " +
                                                       aemc_mcu_reject_name(rp));
    }
  }
  std::printf(
      "cmd examples: %d accepted, %d rejected; other examples: %d refused for their "
      "text, %d not; cmd prefixes: %d; meas examples re-encoded: %zu\n",
      counts["accept"], counts["reject"], counts["text"], counts["other"], counts["prefix"],
      meas_encoded);
  if (counts["accept"] < 100 || counts["reject"] < 1000 || counts["text"] < 20 ||
      counts["prefix"] < 100000 || meas_encoded < 50) {
    std::printf("FAIL: too few examples\n");
    return -1;
  }
  return 0;
}

// Part 1b: text cases the schema examples do not have for cmd (UTF-8 and escape corners,
// escaped and duplicated keys, nesting at the limit, the double overflow boundary), with the
// C++ codec's verdict as the reference.
void TextCases(Tally* t) {
  const std::string head = R"({"v":1,"seq":1,"in_reply_to":5,"t_us":7,"apply_at_us":0,)";
  const std::string u = R"("u":[1,2],"valid_us":9)";
  std::vector<std::string> cases = {
      head + u + R"(,"x\ud800":1})",           // lone high surrogate escape
      head + u + R"(,"x\udc00":1})",           // lone low surrogate escape
      head + u + R"(,"x\ud83d\ude00":1})",     // a pair: valid text, unknown field
      head + u + R"(,"x\ud83d\u0041":1})",     // high surrogate + not a low one
      head + u + ",\"x\xed\xa0\x80\":1}",      // an encoded surrogate
      head + u + ",\"x\xc0\xaf\":1}",          // overlong
      head + u + ",\"x\xf5\x80\x80\x80\":1}",  // beyond U+10FFFF
      head + u + ",\"x\xf4\x90\x80\x80\":1}",  // U+110000
      head + u + ",\"x\xe0\x9f\xbf\":1}",      // overlong 3-byte
      head + u + ",\"x\xf0\x9f\x98\x80\":1}",  // valid 4-byte UTF-8
      head + u + ",\"x\x01\":1}",              // control character
      head + u + R"(,"x\q":1})",               // unknown escape
      head + u + R"(,"\u0073eq":2})",          // "seq" twice, once escaped
      R"({"v":1,"\u0073eq":1,"in_reply_to":5,"t_us":7,"apply_at_us":0,)" + u + "}",
      head + u + R"(,"horizon":{"dt_us":1,"u":[[1,2]],"dt_us":1}})",  // nested duplicate
      head + u + R"(,"b":1,"a":1})",  // two unknown: the first in key order
      head + R"("u":[1,1.7976931348623158e308],"valid_us":9})",
      head +
          R"("u":[1,1.79769313486231580793728971405303415079934132710037826936173778980444968292764750946649017977587207096330286416692887910946555547851940402630657488671505820681908902000708383676273854845817711531764475730270069855571366959622842914819860834936475292719074168444365510704342711559699508093042880177904174497791],"valid_us":9})",
      head +
          R"("u":[1,1.79769313486231580793728971405303415079934132710037826936173778980444968292764750946649017977587207096330286416692887910946555547851940402630657488671505820681908902000708383676273854845817711531764475730270069855571366959622842914819860834936475292719074168444365510704342711559699508093042880177904174497792e0],"valid_us":9})",
      head + R"("u":[1,0.000017976931348623159e313],"valid_us":9})",
      head + R"("u":[-0,1E+2],"valid_us":9})",
      head + R"("u":[1,2],"valid_us":9} )",
      "\xef\xbb\xbf " + head + u + "}",  // BOM, then whitespace
      " \xef\xbb\xbf" + head + u + "}",  // whitespace before the BOM
      head + u + R"(,"horizon":{"dt_us":1,"u":[]}})",
      head + u + R"(,"horizon":[]})",
      head + R"("u":[1,2],"valid_us":9.0})",
      head + R"("u":[1,2],"valid_us":1e20})",
      head + R"("u":[1,2],"valid_us":-9223372036854775809})",
      head + R"("u":[1,2],"valid_us":01})",
      head + R"("u":[1,2],"valid_us":1.})",
      head + R"("u":[1,2],"valid_us":.5})",
      head + R"("u":[1,2,],"valid_us":9})",
      R"({"v":1,})",
      "[1]",
      "",
  };
  for (int depth : {62, 63, 64, 65}) {  // an unknown field nesting to depth + 1 in all
    cases.push_back(head + u + ",\"x\":" + std::string(static_cast<std::size_t>(depth), '[') +
                    std::string(static_cast<std::size_t>(depth), ']') + "}");
  }
  cases.push_back(head + u + ",\"x\":\"" + std::string(4096, 'a') + "\"}");  // too large
  aemc::proto::Limits limits;
  limits.nu = limits.ny = 2;
  const aemc_mcu_config config = Config();
  for (const std::string& p : cases) {
    aemc_mcu_cmd got;
    aemc_mcu_decode_error err;
    const aemc_mcu_reject r = aemc_mcu_decode_cmd(p.data(), p.size(), &config, &got, &err);
    const auto w = aemc::proto::decode_cmd(p, limits);
    const std::string want = w.ok() ? "decoded" : to_string(w.error().reason);
    const bool field_ok = w.ok() || err.field[0] == '\0' || w.error().field == err.field;
    t->Check(want == aemc_mcu_reject_name(r) && field_ok,
             "text case " + p.substr(0, 100) + ": C++ " + want + " " +
                 (w.ok() ? "" : w.error().field) + ", C99 " + aemc_mcu_reject_name(r) + " " +
                 err.field);
    if (w.ok() && r == AEMC_MCU_DECODED) CompareCmd(got, w.value(), "text case " + p, false, t);
  }
  std::printf("text cases: %zu\n", cases.size());
}

// A double of any magnitude: mantissa and binary exponent at random, now and then a subnormal,
// zero or an extreme.
double AnyDouble(std::mt19937_64& rng) {
  const int pick = static_cast<int>(rng() % 20);
  if (pick == 0) return std::ldexp(static_cast<double>(rng() % 1000 + 1), -1074);  // subnormal
  if (pick == 1) return (rng() % 2 ? -1 : 1) * std::numeric_limits<double>::max();
  if (pick == 2) return rng() % 2 ? 0.0 : -0.0;
  if (pick == 3) return static_cast<double>(static_cast<std::int64_t>(rng() % 2000) - 1000) / 8;
  const double m = std::uniform_real_distribution<double>(0.5, 1.0)(rng);
  const int e = static_cast<int>(rng() % 2000) - 1000;
  return (rng() % 2 ? -1 : 1) * std::ldexp(m, e);
}

// Parts 2 and 3 on random values.
void RandomValues(Tally* t) {
  std::mt19937_64 rng(2026);
  aemc::proto::Limits limits;
  limits.nu = limits.ny = 2;
  const aemc_mcu_config config = Config();
  for (int i = 0; i < 3000; ++i) {
    aemc::proto::Cmd c;
    c.seq = rng();
    c.in_reply_to = rng();
    c.t_us = static_cast<std::int64_t>(rng());
    c.apply_at_us = static_cast<std::int64_t>(rng() >> 1);
    c.valid_us = static_cast<std::int64_t>(rng() >> 1) + 1;
    c.u = {AnyDouble(rng), AnyDouble(rng)};
    if (rng() % 2) {
      aemc::proto::Horizon h;
      h.dt_us = static_cast<std::int64_t>(rng() % 100000) + 1;
      h.u.resize(1 + rng() % 32);
      for (auto& row : h.u) row = {AnyDouble(rng), AnyDouble(rng)};
      c.horizon = h;
    }
    const std::string p = aemc::proto::encode(c);
    aemc_mcu_cmd got;
    aemc_mcu_decode_error err;
    const aemc_mcu_reject r = aemc_mcu_decode_cmd(p.data(), p.size(), &config, &got, &err);
    t->Check(r == AEMC_MCU_DECODED,
             "encoded cmd " + p.substr(0, 120) + ": " + aemc_mcu_reject_name(r) + " " + err.field);
    if (r == AEMC_MCU_DECODED) CompareCmd(got, c, "encoded cmd", false, t);

    aemc_mcu_meas_header h{rng(), static_cast<std::int64_t>(rng() >> 1),
                           static_cast<int>(rng() % 2), rng(),
                           static_cast<std::int64_t>(rng() >> 1)};
    const double y[2] = {AnyDouble(rng), AnyDouble(rng)};
    const unsigned ch = static_cast<unsigned>(rng() % 16);
    char buf[512];
    const std::size_t n = aemc_mcu_encode_meas(&h, y, 2, ch, buf, sizeof buf);
    auto back = aemc::proto::decode_meas(std::string_view(buf, n), limits);
    t->Check(n > 0 && back.ok(), "random meas " + std::string(buf, n));
    if (back.ok()) {
      const aemc::proto::Meas& b = back.value();
      t->Check(b.seq == h.seq && b.t_us == h.t_us && b.ch == ch &&
                   b.applied.has_value() == (h.has_applied != 0) &&
                   (!h.has_applied ||
                    (b.applied->seq == h.applied_seq && b.applied->t_us == h.applied_t_us)),
               "random meas fields " + std::string(buf, n));
      for (int k = 0; k < 2; ++k)
        t->Value(b.y[static_cast<std::size_t>(k)], y[k], "random meas y " + std::string(buf, n),
                 false);
    }
  }
  // A config the core refuses (nu beyond the compiled arrays) makes the decoder refuse all.
  {
    aemc_mcu_config wide = config;
    wide.nu = AEMC_MCU_MAX_NU + 1;
    aemc_mcu_cmd got;
    const std::string p =
        R"({"v":1,"seq":1,"in_reply_to":5,"t_us":7,"apply_at_us":0,"u":[1,2,3],"valid_us":9})";
    t->Check(aemc_mcu_decode_cmd(p.data(), p.size(), &wide, &got, nullptr) == AEMC_MCU_WRONG_SIZE,
             "nu beyond AEMC_MCU_MAX_NU decoded");
  }
  // Bad input to the encoder: non-finite y, ch > 15, a buffer too small.
  aemc_mcu_meas_header h{1, 0, 0, 0, 0};
  const double bad[2] = {std::numeric_limits<double>::quiet_NaN(), 1};
  char buf[64];
  t->Check(aemc_mcu_encode_meas(&h, bad, 2, 0, buf, sizeof buf) == 0, "NaN y encoded");
  const double good[2] = {1, 2};
  t->Check(aemc_mcu_encode_meas(&h, good, 2, 16, buf, sizeof buf) == 0, "ch 16 encoded");
  t->Check(aemc_mcu_encode_meas(&h, good, 2, 0, buf, 10) == 0, "too small a buffer");
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 3) {
    std::fprintf(stderr, "usage: %s <proto_schema_examples> <work dir>\n", argv[0]);
    return 2;
  }
  Tally t;
  if (SchemaExamples(argv[1], argv[2], &t) != 0) return 1;
  TextCases(&t);
  RandomValues(&t);
  std::printf("numbers compared: %zu, exactly equal: %zu, largest difference: %llu ulps\n",
              t.values, t.exact, static_cast<unsigned long long>(t.worst_ulps));
  if (t.failures != 0) {
    std::printf("FAIL: %zu differences between the C99 and the C++ codec\n", t.failures);
    return 1;
  }
  std::printf("OK: the C99 codec agrees with the C++ codec\n");
  return 0;
}
