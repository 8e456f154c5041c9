// Strict decoding and canonical encoding of the protocol v1 payloads with nlohmann-json.
#include "aemc/proto/codec.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <exception>
#include <functional>
#include <initializer_list>
#include <limits>
#include <nlohmann/json.hpp>
#include <optional>
#include <utility>
#include <vector>

#include "aemc/proto/topics.h"

namespace aemc::proto {
namespace {

using nlohmann::json;
using Err = std::optional<DecodeError>;

constexpr std::int64_t kI64Min = std::numeric_limits<std::int64_t>::min();
constexpr std::int64_t kI64Max = std::numeric_limits<std::int64_t>::max();
constexpr std::uint64_t kU64Max = std::numeric_limits<std::uint64_t>::max();
constexpr std::size_t kSizeMax = std::numeric_limits<std::size_t>::max();
// Far deeper than any valid payload (4 levels), shallow enough for recursive dump().
constexpr std::size_t kMaxDepth = 64;
// Longest excerpt of untrusted text placed in an error.
constexpr std::size_t kMaxShown = 64;

Err fail(Reject reason, std::string field, std::string detail) {
  return DecodeError{reason, std::move(field), std::move(detail)};
}

// Printable ASCII rendering of untrusted bytes (others as \xNN), cut to max_bytes of input,
// so error texts are safe in logs and in JSON (no control characters, no broken UTF-8).
std::string sanitize(std::string_view s, std::size_t max_bytes = kMaxShown) {
  std::string out;
  const std::size_t n = std::min(s.size(), max_bytes);
  out.reserve(n + 3);
  for (std::size_t i = 0; i < n; ++i) {
    const auto c = static_cast<unsigned char>(s[i]);
    if (c >= 0x20 && c < 0x7f) {
      out += static_cast<char>(c);
    } else {
      char buf[8];
      std::snprintf(buf, sizeof buf, "\\x%02x", static_cast<unsigned>(c));
      out += buf;
    }
  }
  if (s.size() > n) out += "...";
  return out;
}

// A JSON value as it would be written, for error texts.
std::string show(const json& j) {
  return sanitize(j.dump(-1, ' ', /*ensure_ascii=*/true, json::error_handler_t::replace));
}

std::string member(const std::string& path, std::string_view key) {
  std::string k = sanitize(key);
  return path.empty() ? k : path + "." + k;
}

std::string element(const std::string& path, std::size_t i) {
  return path + "[" + std::to_string(i) + "]";
}

// JSON Schema's name for the type of a value.
const char* kind_of(const json& j) {
  switch (j.type()) {
    case json::value_t::null:
      return "null";
    case json::value_t::boolean:
      return "boolean";
    case json::value_t::string:
      return "string";
    case json::value_t::object:
      return "object";
    case json::value_t::array:
      return "array";
    case json::value_t::number_integer:
    case json::value_t::number_unsigned:
      return "integer";
    case json::value_t::number_float:
      return "number";
    default:
      return "value";
  }
}

std::string got(const json& j) { return std::string(kind_of(j)) + " " + show(j); }

// ---------------------------------------------------------------------------------------------
// Parsing: nlohmann's SAX parser into our own DOM builder, which additionally rejects duplicate
// keys (nlohmann and Python both keep the last one silently) and nesting deeper than kMaxDepth,
// and knows the JSON path of the value it is at, to name the field of a parse-time rejection.

class DomBuilder final : public nlohmann::json_sax<json> {
 public:
  bool null() override { return add(json(nullptr)); }
  bool boolean(bool b) override { return add(json(b)); }
  bool number_integer(number_integer_t v) override { return add(json(v)); }
  bool number_unsigned(number_unsigned_t v) override { return add(json(v)); }
  bool number_float(number_float_t v, const string_t& /*lexeme*/) override { return add(json(v)); }
  bool string(string_t& s) override { return add(json(std::move(s))); }
  bool binary(binary_t& /*b*/) override {  // Not produced by the JSON parser.
    return stop(Reject::kMalformedJson, "", "binary value");
  }
  bool start_object(std::size_t /*elements*/) override { return open(json::object()); }
  bool key(string_t& k) override {
    key_ = std::move(k);
    return true;
  }
  bool end_object() override { return close(); }
  bool start_array(std::size_t /*elements*/) override { return open(json::array()); }
  bool end_array() override { return close(); }
  bool parse_error(std::size_t /*position*/, const std::string& last_token,
                   const json::exception& ex) override {
    // nlohmann reports a number literal that overflows double (1e999, or an integer of 400
    // digits) as out_of_range.406 instead of producing infinity.
    if (ex.id == 406) {
      return stop(Reject::kNonFinite, path_of_next_value(),
                  "number " + sanitize(last_token) + " is not finite (overflows double)");
    }
    std::string what = ex.what();
    // Drop the "[json.exception.parse_error.101] " tag; keep "parse error at line 1, ...".
    if (const auto end = what.find("] "); end != std::string::npos && what[0] == '[') {
      what.erase(0, end + 2);
    }
    return stop(Reject::kMalformedJson, "", sanitize(what, 160));
  }

  json& root() { return root_; }
  DecodeError error() const { return DecodeError{reason_, field_, detail_}; }

 private:
  bool stop(Reject reason, std::string field, std::string detail) {
    reason_ = reason;
    field_ = std::move(field);
    detail_ = std::move(detail);
    return false;
  }

  // Path of the value the parser is about to deliver: through every open container (an open
  // child is always its parent's newest element) to the current key or next array index.
  std::string path_of_next_value() const {
    std::string path;
    for (std::size_t i = 0; i < stack_.size(); ++i) {
      const json& parent = *stack_[i];
      const bool last = i + 1 == stack_.size();
      if (parent.is_array()) {
        path = element(path, last ? parent.size() : parent.size() - 1);
      } else {
        path = member(path, last ? key_ : open_keys_[i + 1]);
      }
    }
    return path;
  }

  // Places v in the current container; returns its address (stable: children of an open
  // container are only appended to it, and objects are std::map).
  json* place(json&& v) {
    if (stack_.empty()) {
      root_ = std::move(v);
      return &root_;
    }
    json& parent = *stack_.back();
    if (parent.is_array()) {
      parent.push_back(std::move(v));
      return &parent.back();
    }
    auto& obj = parent.get_ref<json::object_t&>();
    auto [it, inserted] = obj.emplace(key_, std::move(v));
    if (!inserted) {
      stop(Reject::kMalformedJson, path_of_next_value(),
           "duplicate key \"" + sanitize(key_) + "\"");
      return nullptr;
    }
    return &it->second;
  }
  bool add(json&& v) { return place(std::move(v)) != nullptr; }
  bool open(json&& container) {
    if (stack_.size() >= kMaxDepth) {
      return stop(Reject::kMalformedJson, "",
                  "nesting deeper than " + std::to_string(kMaxDepth) + " levels");
    }
    const bool in_object = !stack_.empty() && stack_.back()->is_object();
    json* p = place(std::move(container));
    if (p == nullptr) return false;
    stack_.push_back(p);
    open_keys_.push_back(in_object ? key_ : std::string());
    return true;
  }
  bool close() {
    stack_.pop_back();
    open_keys_.pop_back();
    return true;
  }

  json root_;
  std::vector<json*> stack_;
  std::vector<std::string> open_keys_;  // key under which stack_[i] sits in its parent
  std::string key_;
  Reject reason_ = Reject::kMalformedJson;
  std::string field_;
  std::string detail_ = "not valid JSON";
};

// ---------------------------------------------------------------------------------------------
// Field readers. Each returns the first violation, or nullopt with `out` set.

const json* find(const json& obj, std::string_view key) {
  const auto it = obj.find(std::string(key));
  return it == obj.end() ? nullptr : &*it;
}

Err missing(const std::string& path, std::string_view key) {
  const std::string f = member(path, key);
  return fail(Reject::kMissingField, f, "required field \"" + f + "\" is absent");
}

Err expect_object(const json& j, const std::string& path) {
  if (j.is_object()) return std::nullopt;
  return fail(Reject::kWrongType, path, "expected object, got " + got(j));
}

Err expect_array(const json& j, const std::string& path) {
  if (j.is_array()) return std::nullopt;
  return fail(Reject::kWrongType, path, "expected array, got " + got(j));
}

// Every key of obj must be in `allowed`; std::map order makes the reported one deterministic.
Err check_keys(const json& obj, const std::string& path,
               std::initializer_list<std::string_view> allowed) {
  for (const auto& item : obj.items()) {
    const std::string& k = item.key();
    if (std::find(allowed.begin(), allowed.end(), std::string_view(k)) != allowed.end()) continue;
    std::string names;
    for (const auto a : allowed) {
      if (!names.empty()) names += ", ";
      names += a;
    }
    return fail(Reject::kUnknownField, member(path, k),
                "unknown field \"" + sanitize(k) + "\"; allowed: " + names);
  }
  return std::nullopt;
}

// Why a non-integer JSON value is not acceptable where an integer is required.
Err not_integer(const json& j, const std::string& path) {
  if (j.is_number_float()) {
    const double d = j.get<double>();
    if (!std::isfinite(d)) {
      return fail(Reject::kNonFinite, path, "number is not finite (overflows double)");
    }
    // nlohmann stores integer literals beyond [-2^63, 2^64) as doubles: report those as range.
    if (std::floor(d) == d && (d >= 0x1p64 || d < -0x1p63)) {
      return fail(Reject::kOutOfRange, path, show(j) + " is outside the 64-bit integer range");
    }
    return fail(Reject::kWrongType, path,
                "expected integer, got number " + show(j) +
                    " (write integers without fraction or exponent)");
  }
  return fail(Reject::kWrongType, path, "expected integer, got " + got(j));
}

Err read_int(const json& j, const std::string& path, std::int64_t lo, std::int64_t hi,
             std::int64_t& out) {
  if (!j.is_number_integer()) return not_integer(j, path);
  bool in_range = false;
  std::int64_t v = 0;
  if (j.is_number_unsigned()) {
    const auto u = j.get<std::uint64_t>();
    if (u <= static_cast<std::uint64_t>(kI64Max)) {
      v = static_cast<std::int64_t>(u);
      in_range = v >= lo && v <= hi;
    }
  } else {
    v = j.get<std::int64_t>();
    in_range = v >= lo && v <= hi;
  }
  if (!in_range) {
    return fail(Reject::kOutOfRange, path,
                show(j) + " is outside [" + std::to_string(lo) + ", " + std::to_string(hi) + "]");
  }
  out = v;
  return std::nullopt;
}

Err read_uint(const json& j, const std::string& path, std::uint64_t hi, std::uint64_t& out) {
  if (!j.is_number_integer()) return not_integer(j, path);
  // nlohmann stores literals without '-' as unsigned, and "-0" as a signed 0.
  const bool negative = !j.is_number_unsigned() && j.get<std::int64_t>() < 0;
  if (negative || j.get<std::uint64_t>() > hi) {
    return fail(Reject::kOutOfRange, path, show(j) + " is outside [0, " + std::to_string(hi) + "]");
  }
  out = j.get<std::uint64_t>();
  return std::nullopt;
}

enum class Bound { kAny, kNonNegative, kPositive };

Err read_number(const json& j, const std::string& path, Bound bound, double& out) {
  if (!j.is_number()) return fail(Reject::kWrongType, path, "expected number, got " + got(j));
  const double d = j.get<double>();
  if (!std::isfinite(d)) {
    return fail(Reject::kNonFinite, path, "number is not finite (overflows double)");
  }
  if (bound == Bound::kNonNegative && !(d >= 0.0)) {
    return fail(Reject::kOutOfRange, path, show(j) + " is negative; must be >= 0");
  }
  if (bound == Bound::kPositive && !(d > 0.0)) {
    return fail(Reject::kOutOfRange, path, show(j) + " must be > 0");
  }
  out = d;
  return std::nullopt;
}

Err check_size(const json& arr, const std::string& path, std::size_t lo, std::size_t hi) {
  const std::size_t n = arr.size();
  if (n >= lo && n <= hi) return std::nullopt;
  std::string want = std::to_string(lo);
  if (hi != lo) want += hi == kSizeMax ? " or more" : ".." + std::to_string(hi);
  return fail(Reject::kWrongSize, path,
              path + " has " + std::to_string(n) + " elements, expected " + want);
}

Err read_vector(const json& j, const std::string& path, std::size_t lo, std::size_t hi,
                std::vector<double>& out) {
  if (auto e = expect_array(j, path)) return e;
  if (auto e = check_size(j, path, lo, hi)) return e;
  out.clear();
  out.reserve(j.size());
  for (std::size_t i = 0; i < j.size(); ++i) {
    double d = 0.0;
    if (auto e = read_number(j[i], element(path, i), Bound::kAny, d)) return e;
    out.push_back(d);
  }
  return std::nullopt;
}

Err read_eigenvalues(const json& j, const std::string& path,
                     std::vector<std::complex<double>>& out) {
  if (auto e = expect_array(j, path)) return e;
  out.clear();
  out.reserve(j.size());
  std::vector<double> pair;
  for (std::size_t i = 0; i < j.size(); ++i) {
    if (auto e = read_vector(j[i], element(path, i), 2, 2, pair)) return e;
    out.emplace_back(pair[0], pair[1]);
  }
  return std::nullopt;
}

// Required-field variants: the field must be present in obj.
template <typename Reader, typename... Args>
Err required(const json& obj, const std::string& path, std::string_view key, Reader reader,
             Args&&... args) {
  const json* j = find(obj, key);
  if (j == nullptr) return missing(path, key);
  return reader(*j, member(path, key), std::forward<Args>(args)...);
}

// ---------------------------------------------------------------------------------------------
// The frame every decoder shares: size, parse, object, version; then the body.

template <typename T>
DecodeResult<T> decode_with(std::string_view payload, const Limits& limits,
                            const std::function<Err(const json&, T&)>& body) noexcept {
  try {
    if (payload.size() > limits.max_payload_bytes) {
      return DecodeError{Reject::kTooLarge, "",
                         "payload of " + std::to_string(payload.size()) +
                             " bytes exceeds the limit of " +
                             std::to_string(limits.max_payload_bytes)};
    }
    DomBuilder builder;
    const bool parsed = json::sax_parse(payload.data(), payload.data() + payload.size(), &builder);
    if (!parsed) return builder.error();
    const json& root = builder.root();
    if (!root.is_object()) {
      return DecodeError{Reject::kNotObject, "", "expected a JSON object, got " + got(root)};
    }
    const json* v = find(root, "v");
    if (v == nullptr) return *missing("", "v");
    if (!v->is_number_integer()) return *not_integer(*v, "v");
    const bool is_v1 = v->is_number_unsigned() ? v->get<std::uint64_t>() == kVersion
                                               : v->get<std::int64_t>() == kVersion;
    if (!is_v1) {
      return DecodeError{Reject::kWrongVersion, "v",
                         "version " + show(*v) + " is not supported; this codec speaks " +
                             std::to_string(kVersion)};
    }
    T msg{};
    if (auto e = body(root, msg)) return std::move(*e);
    return DecodeResult<T>(std::move(msg));
  } catch (const std::exception& ex) {
    // Not expected (bad_alloc at most): report rather than let it escape the decoder.
    return DecodeError{Reject::kMalformedJson, "", sanitize(ex.what(), 160)};
  } catch (...) {
    return DecodeError{Reject::kMalformedJson, "", "unknown error while decoding"};
  }
}

Err meas_body(const json& root, const Limits& limits, Meas& m) {
  if (auto e = check_keys(root, "", {"v", "seq", "t_us", "ticks", "y", "ch", "applied"})) {
    return e;
  }
  if (auto e = required(root, "", "seq", read_uint, kU64Max, m.seq)) return e;
  const json* t = find(root, "t_us");
  const json* k = find(root, "ticks");
  if (t != nullptr && k != nullptr) {
    return fail(Reject::kConflictingFields, "ticks",
                "t_us and ticks are mutually exclusive; give exactly one");
  }
  if (t == nullptr && k == nullptr) {
    return fail(Reject::kMissingField, "t_us", "one of t_us or ticks is required");
  }
  if (t != nullptr) {
    std::int64_t v = 0;
    if (auto e = read_int(*t, "t_us", 0, kI64Max, v)) return e;
    m.t_us = v;
  } else {
    std::uint64_t v = 0;
    if (auto e = read_uint(*k, "ticks", std::numeric_limits<std::uint32_t>::max(), v)) return e;
    m.ticks = static_cast<std::uint32_t>(v);
  }
  if (auto e = required(root, "", "y", read_vector,
                        limits.ny_min > 0 ? std::min(limits.ny_min, limits.ny) : limits.ny,
                        limits.ny, m.y))
    return e;
  if (const json* c = find(root, "ch")) {
    std::uint64_t v = 0;
    if (auto e = read_uint(*c, "ch", 15, v)) return e;
    m.ch = static_cast<std::uint32_t>(v);
  }
  if (const json* a = find(root, "applied")) {
    const std::string path = "applied";
    if (auto e = expect_object(*a, path)) return e;
    if (auto e = check_keys(*a, path, {"seq", "t_us"})) return e;
    Applied applied;
    if (auto e = required(*a, path, "seq", read_uint, kU64Max, applied.seq)) return e;
    if (auto e = required(*a, path, "t_us", read_int, 0, kI64Max, applied.t_us)) return e;
    m.applied = applied;
  }
  return std::nullopt;
}

// A command's horizon {"dt_us", "u": [[nu values], ...]} at `path`.
Err read_horizon(const json& h, const std::string& path, const Limits& limits, Horizon& horizon) {
  if (auto e = expect_object(h, path)) return e;
  if (auto e = check_keys(h, path, {"dt_us", "u"})) return e;
  if (auto e = required(h, path, "dt_us", read_int, 1, kI64Max, horizon.dt_us)) return e;
  const json* u = find(h, "u");
  if (u == nullptr) return missing(path, "u");
  const std::string upath = member(path, "u");
  if (auto e = expect_array(*u, upath)) return e;
  if (auto e = check_size(*u, upath, 1, limits.max_horizon)) return e;
  horizon.u.resize(u->size());
  for (std::size_t i = 0; i < u->size(); ++i) {
    if (auto e = read_vector((*u)[i], element(upath, i), limits.nu, limits.nu, horizon.u[i])) {
      return e;
    }
  }
  return std::nullopt;
}

Err cmd_body(const json& root, const Limits& limits, Cmd& c) {
  if (auto e = check_keys(
          root, "",
          {"v", "seq", "in_reply_to", "t_us", "apply_at_us", "u", "horizon", "valid_us"})) {
    return e;
  }
  if (auto e = required(root, "", "seq", read_uint, kU64Max, c.seq)) return e;
  if (auto e = required(root, "", "in_reply_to", read_uint, kU64Max, c.in_reply_to)) return e;
  if (auto e = required(root, "", "t_us", read_int, kI64Min, kI64Max, c.t_us)) return e;
  if (auto e = required(root, "", "apply_at_us", read_int, 0, kI64Max, c.apply_at_us)) return e;
  if (auto e = required(root, "", "u", read_vector, limits.nu, limits.nu, c.u)) return e;
  if (const json* h = find(root, "horizon")) {
    Horizon horizon;
    if (auto e = read_horizon(*h, "horizon", limits, horizon)) return e;
    c.horizon = std::move(horizon);
  }
  if (auto e = required(root, "", "valid_us", read_int, 1, kI64Max, c.valid_us)) return e;
  return std::nullopt;
}

Err target_body(const json& root, Target& t) {
  if (auto e = check_keys(root, "", {"v", "r", "mode", "limits"})) return e;
  // "r": a number (axis 0) or one number per reference axis of a multi-input plant.
  if (const json* r = find(root, "r"); r != nullptr && r->is_array()) {
    if (auto e = read_vector(*r, "r", 1, kMaxTargetAxes, t.r_axes)) return e;
    t.r = t.r_axes[0];
  } else if (auto e = required(root, "", "r", read_number, Bound::kAny, t.r)) {
    return e;
  }
  if (const json* m = find(root, "mode")) {
    if (!m->is_string()) return fail(Reject::kWrongType, "mode", "expected string, got " + got(*m));
    const auto& s = m->get_ref<const std::string&>();
    if (s == "position") {
      t.mode = Target::Mode::kPosition;
    } else if (s == "velocity") {
      t.mode = Target::Mode::kVelocity;
    } else {
      return fail(Reject::kOutOfRange, "mode",
                  show(*m) + " is not one of \"position\", \"velocity\"");
    }
  }
  if (const json* l = find(root, "limits")) {
    const std::string path = "limits";
    if (auto e = expect_object(*l, path)) return e;
    if (auto e = check_keys(*l, path, {"v_max", "a_max"})) return e;
    MotionLimits limits;
    double d = 0.0;
    if (const json* v = find(*l, "v_max")) {
      if (auto e = read_number(*v, member(path, "v_max"), Bound::kPositive, d)) return e;
      limits.v_max = d;
    }
    if (const json* a = find(*l, "a_max")) {
      if (auto e = read_number(*a, member(path, "a_max"), Bound::kPositive, d)) return e;
      limits.a_max = d;
    }
    t.limits = limits;
  }
  return std::nullopt;
}

Err state_body(const json& root, State& s) {
  if (auto e = check_keys(root, "",
                          {"v", "t_us", "plant_t_us", "x_hat", "d_hat", "T_s", "eig_obs", "eig_ctl",
                           "delay_s", "counters", "r_ref"})) {
    return e;
  }
  if (auto e = required(root, "", "t_us", read_int, kI64Min, kI64Max, s.t_us)) return e;
  if (auto e = required(root, "", "plant_t_us", read_int, 0, kI64Max, s.plant_t_us)) return e;
  if (auto e = required(root, "", "x_hat", read_vector, std::size_t{1}, kSizeMax, s.x_hat))
    return e;
  if (auto e = required(root, "", "d_hat", read_vector, std::size_t{0}, kSizeMax, s.d_hat))
    return e;
  if (auto e = required(root, "", "T_s", read_number, Bound::kNonNegative, s.T_s)) return e;
  if (auto e = required(root, "", "eig_obs", read_eigenvalues, s.eig_obs)) return e;
  if (auto e = required(root, "", "eig_ctl", read_eigenvalues, s.eig_ctl)) return e;
  const json* d = find(root, "delay_s");
  if (d == nullptr) return missing("", "delay_s");
  if (!d->is_null()) {
    double v = 0.0;
    if (!d->is_number()) {
      return fail(Reject::kWrongType, "delay_s", "expected number or null, got " + got(*d));
    }
    if (auto e = read_number(*d, "delay_s", Bound::kAny, v)) return e;
    s.delay_s = v;
  }
  const json* c = find(root, "counters");
  if (c == nullptr) return missing("", "counters");
  if (auto e = expect_object(*c, "counters")) return e;
  for (const auto& item : c->items()) {
    std::uint64_t n = 0;
    if (auto e = read_uint(item.value(), member("counters", item.key()), kU64Max, n)) return e;
    s.counters.emplace(item.key(), n);
  }
  if (const json* r = find(root, "r_ref")) {
    std::vector<double> r_ref;
    if (auto e = read_vector(*r, "r_ref", std::size_t{1}, kSizeMax, r_ref)) return e;
    s.r_ref = std::move(r_ref);
  }
  return std::nullopt;
}

Err status_body(const json& root, Status& s) {
  if (auto e = check_keys(root, "", {"v", "state", "version", "plants", "t_us"})) return e;
  const json* st = find(root, "state");
  if (st == nullptr) return missing("", "state");
  if (!st->is_string())
    return fail(Reject::kWrongType, "state", "expected string, got " + got(*st));
  const auto& name = st->get_ref<const std::string&>();
  if (name == "online") {
    s.state = Status::State::kOnline;
  } else if (name == "offline") {
    s.state = Status::State::kOffline;
  } else {
    return fail(Reject::kOutOfRange, "state", show(*st) + " is not one of \"online\", \"offline\"");
  }
  if (const json* v = find(root, "version")) {
    if (!v->is_string()) {
      return fail(Reject::kWrongType, "version", "expected string, got " + got(*v));
    }
    s.version = v->get<std::string>();
  }
  if (const json* p = find(root, "plants")) {
    if (auto e = expect_array(*p, "plants")) return e;
    std::vector<std::string> plants;
    plants.reserve(p->size());
    for (std::size_t i = 0; i < p->size(); ++i) {
      const json& id = (*p)[i];
      const std::string path = element("plants", i);
      if (!id.is_string()) return fail(Reject::kWrongType, path, "expected string, got " + got(id));
      if (!is_valid_id(id.get_ref<const std::string&>())) {
        return fail(Reject::kOutOfRange, path,
                    show(id) + " is not a valid id (1 to 64 of [A-Za-z0-9_-])");
      }
      plants.push_back(id.get<std::string>());
    }
    s.plants = std::move(plants);
  }
  if (const json* t = find(root, "t_us")) {
    std::int64_t v = 0;
    if (auto e = read_int(*t, "t_us", kI64Min, kI64Max, v)) return e;
    s.t_us = v;
  }
  return std::nullopt;
}

Err read_bool(const json& j, const std::string& path, bool& out) {
  if (!j.is_boolean()) return fail(Reject::kWrongType, path, "expected boolean, got " + got(j));
  out = j.get<bool>();
  return std::nullopt;
}

Err read_channel(const json& j, const std::string& path, std::uint32_t& out) {
  std::uint64_t v = 0;
  if (auto e = read_uint(j, path, 15, v)) return e;
  out = static_cast<std::uint32_t>(v);
  return std::nullopt;
}

// A string field that must be one of `names`; *index receives its position.
Err read_enum(const json& obj, const std::string& path, std::string_view key,
              std::initializer_list<std::string_view> names, std::size_t& index) {
  const json* j = find(obj, key);
  if (j == nullptr) return missing(path, key);
  const std::string f = member(path, key);
  if (!j->is_string()) return fail(Reject::kWrongType, f, "expected string, got " + got(*j));
  const auto& s = j->get_ref<const std::string&>();
  std::size_t i = 0;
  std::string all;
  for (const auto n : names) {
    if (s == n) {
      index = i;
      return std::nullopt;
    }
    all += (i++ ? ", \"" : "\"") + std::string(n) + "\"";
  }
  return fail(Reject::kOutOfRange, f, show(*j) + " is not one of " + all);
}

constexpr const char* kCommandStates[] = {"planned", "confirmed", "lost"};

Err checkpoint_entry(const json& j, const std::string& path, Checkpoint::Entry& h) {
  if (auto e = expect_object(j, path)) return e;
  if (auto e = check_keys(j, path, {"t_us", "ch", "y", "x", "p", "e", "e_ch", "T_s"})) return e;
  if (auto e = required(j, path, "t_us", read_int, kI64Min, kI64Max, h.t_us)) return e;
  if (auto e = required(j, path, "ch", read_channel, h.ch)) return e;
  if (auto e = required(j, path, "y", read_number, Bound::kAny, h.y)) return e;
  if (auto e = required(j, path, "x", read_vector, std::size_t{1}, kCheckpointMaxStates, h.x)) {
    return e;
  }
  if (auto e = required(j, path, "p", read_number, Bound::kAny, h.p)) return e;
  if (auto e = required(j, path, "e", read_number, Bound::kAny, h.e)) return e;
  if (auto e = required(j, path, "e_ch", read_channel, h.e_ch)) return e;
  if (auto e = required(j, path, "T_s", read_number, Bound::kNonNegative, h.T_s)) return e;
  return std::nullopt;
}

Err checkpoint_ref(const json& j, const std::string& path, Checkpoint::Reference& r) {
  if (auto e = expect_object(j, path)) return e;
  if (auto e = check_keys(
          j, path, {"t0_us", "p", "v", "a", "dt", "acc", "target", "mode", "v_max", "a_max"})) {
    return e;
  }
  if (auto e = required(j, path, "t0_us", read_int, kI64Min, kI64Max, r.t0_us)) return e;
  if (auto e = required(j, path, "p", read_number, Bound::kAny, r.p)) return e;
  if (auto e = required(j, path, "v", read_number, Bound::kAny, r.v)) return e;
  if (auto e = required(j, path, "a", read_number, Bound::kAny, r.a)) return e;
  if (auto e = required(j, path, "dt", read_vector, std::size_t{3}, std::size_t{3}, r.dt)) return e;
  for (std::size_t i = 0; i < r.dt.size(); ++i) {
    if (r.dt[i] < 0.0) {
      return fail(Reject::kOutOfRange, element(member(path, "dt"), i),
                  std::to_string(r.dt[i]) + " is negative; must be >= 0");
    }
  }
  if (auto e = required(j, path, "acc", read_vector, std::size_t{3}, std::size_t{3}, r.acc)) {
    return e;
  }
  if (auto e = required(j, path, "target", read_number, Bound::kAny, r.target)) return e;
  std::size_t mode = 0;
  if (auto e = read_enum(j, path, "mode", {"position", "velocity"}, mode)) return e;
  r.mode = mode == 1 ? Target::Mode::kVelocity : Target::Mode::kPosition;
  if (auto e = required(j, path, "v_max", read_number, Bound::kPositive, r.v_max)) return e;
  if (auto e = required(j, path, "a_max", read_number, Bound::kPositive, r.a_max)) return e;
  return std::nullopt;
}

Err checkpoint_cmd(const json& j, const std::string& path, const Limits& limits,
                   Checkpoint::Command& c) {
  if (auto e = expect_object(j, path)) return e;
  if (auto e = check_keys(
          j, path,
          {"seq", "ref_us", "effect_us", "u", "horizon", "valid_us", "on_arrival", "state"})) {
    return e;
  }
  if (auto e = required(j, path, "seq", read_uint, kU64Max, c.seq)) return e;
  if (auto e = required(j, path, "ref_us", read_int, kI64Min, kI64Max, c.ref_us)) return e;
  if (auto e = required(j, path, "effect_us", read_int, kI64Min, kI64Max, c.effect_us)) return e;
  if (auto e = required(j, path, "u", read_vector, limits.nu, limits.nu, c.u)) return e;
  if (const json* h = find(j, "horizon")) {
    Horizon horizon;
    if (auto e = read_horizon(*h, member(path, "horizon"), limits, horizon)) return e;
    c.horizon = std::move(horizon);
  }
  if (auto e = required(j, path, "valid_us", read_int, 0, kI64Max, c.valid_us)) return e;
  if (auto e = required(j, path, "on_arrival", read_bool, c.on_arrival)) return e;
  std::size_t state = 0;
  if (auto e = read_enum(j, path, "state",
                         {kCommandStates[0], kCommandStates[1], kCommandStates[2]}, state)) {
    return e;
  }
  c.state = static_cast<Checkpoint::Command::State>(state);
  return std::nullopt;
}

Err checkpoint_body(const json& root, const Limits& limits, Checkpoint& c) {
  if (auto e = check_keys(
          root, "",
          {"v", "t_us", "seq", "meas_seq", "shift_us", "T_s", "hist", "ref", "cmds", "delay"})) {
    return e;
  }
  if (auto e = required(root, "", "t_us", read_int, kI64Min, kI64Max, c.t_us)) return e;
  if (auto e = required(root, "", "seq", read_uint, kU64Max, c.seq)) return e;
  if (c.seq == 0) return fail(Reject::kOutOfRange, "seq", "0 is outside [1, 2^64 - 1]");
  if (auto e = required(root, "", "meas_seq", read_uint, kU64Max, c.meas_seq)) return e;
  if (auto e = required(root, "", "shift_us", read_int, kI64Min, kI64Max, c.shift_us)) return e;
  if (auto e = required(root, "", "T_s", read_number, Bound::kNonNegative, c.T_s)) return e;
  const json* hist = find(root, "hist");
  if (hist == nullptr) return missing("", "hist");
  if (auto e = expect_array(*hist, "hist")) return e;
  if (auto e = check_size(*hist, "hist", 1, kCheckpointMaxHistory)) return e;
  c.hist.resize(hist->size());
  for (std::size_t i = 0; i < hist->size(); ++i) {
    if (auto e = checkpoint_entry((*hist)[i], element("hist", i), c.hist[i])) return e;
  }
  const json* ref = find(root, "ref");
  if (ref == nullptr) return missing("", "ref");
  if (auto e = checkpoint_ref(*ref, "ref", c.ref)) return e;
  const json* cmds = find(root, "cmds");
  if (cmds == nullptr) return missing("", "cmds");
  if (auto e = expect_array(*cmds, "cmds")) return e;
  if (auto e = check_size(*cmds, "cmds", 0, kCheckpointMaxCommands)) return e;
  c.cmds.resize(cmds->size());
  for (std::size_t i = 0; i < cmds->size(); ++i) {
    if (auto e = checkpoint_cmd((*cmds)[i], element("cmds", i), limits, c.cmds[i])) return e;
  }
  if (const json* d = find(root, "delay")) {
    const std::string path = "delay";
    if (auto e = expect_object(*d, path)) return e;
    if (auto e = check_keys(*d, path, {"offset_us", "uplink_us", "loop_us"})) return e;
    Checkpoint::Delay delay;
    if (auto e = required(*d, path, "offset_us", read_int, kI64Min, kI64Max, delay.offset_us)) {
      return e;
    }
    if (auto e = required(*d, path, "uplink_us", read_int, kI64Min, kI64Max, delay.uplink_us)) {
      return e;
    }
    if (auto e = required(*d, path, "loop_us", read_int, 0, kI64Max, delay.loop_us)) return e;
    c.delay = delay;
  }
  return std::nullopt;
}

json eigen_json(const std::vector<std::complex<double>>& eig) {
  json a = json::array();
  for (const auto& z : eig) a.push_back(json::array({z.real(), z.imag()}));
  return a;
}

std::string dump(const json& j) {
  return j.dump(-1, ' ', /*ensure_ascii=*/false, json::error_handler_t::replace);
}

}  // namespace

bool Limits::is_valid(std::string* error) const {
  const std::pair<const char*, std::size_t> members[] = {{"max_payload_bytes", max_payload_bytes},
                                                         {"ny", ny},
                                                         {"nu", nu},
                                                         {"max_horizon", max_horizon}};
  for (const auto& [name, value] : members) {
    if (value < 1) {
      if (error != nullptr) {
        *error = std::string("Limits.") + name + " = " + std::to_string(value) + " must be >= 1";
      }
      return false;
    }
  }
  return true;
}

DecodeResult<Meas> decode_meas(std::string_view payload, const Limits& limits) {
  return decode_with<Meas>(payload, limits,
                           [&](const json& root, Meas& m) { return meas_body(root, limits, m); });
}

DecodeResult<Cmd> decode_cmd(std::string_view payload, const Limits& limits) {
  return decode_with<Cmd>(payload, limits,
                          [&](const json& root, Cmd& c) { return cmd_body(root, limits, c); });
}

DecodeResult<Target> decode_target(std::string_view payload, const Limits& limits) {
  return decode_with<Target>(payload, limits, target_body);
}

DecodeResult<State> decode_state(std::string_view payload, const Limits& limits) {
  return decode_with<State>(payload, limits, state_body);
}

DecodeResult<Status> decode_status(std::string_view payload, const Limits& limits) {
  return decode_with<Status>(payload, limits, status_body);
}

std::string encode(const Meas& m) {
  json j = {{"v", kVersion}, {"seq", m.seq}, {"y", m.y}};
  if (m.t_us) j["t_us"] = *m.t_us;
  if (m.ticks) j["ticks"] = *m.ticks;
  if (m.ch != 0) j["ch"] = m.ch;
  if (m.applied) j["applied"] = {{"seq", m.applied->seq}, {"t_us", m.applied->t_us}};
  return dump(j);
}

std::string encode(const Cmd& c) {
  std::string out;
  encode(c, &out);
  return out;
}

std::string encode(const Target& t) {
  json j = {{"v", kVersion}, {"r", t.r}};
  if (!t.r_axes.empty()) j["r"] = t.r_axes;
  if (t.mode != Target::Mode::kPosition) j["mode"] = to_string(t.mode);
  if (t.limits) {
    json l = json::object();
    if (t.limits->v_max) l["v_max"] = *t.limits->v_max;
    if (t.limits->a_max) l["a_max"] = *t.limits->a_max;
    j["limits"] = std::move(l);
  }
  return dump(j);
}

std::string encode(const State& s) {
  json counters = json::object();
  for (const auto& [name, n] : s.counters) counters[name] = n;
  json j = {{"v", kVersion},
            {"t_us", s.t_us},
            {"plant_t_us", s.plant_t_us},
            {"x_hat", s.x_hat},
            {"d_hat", s.d_hat},
            {"T_s", s.T_s},
            {"eig_obs", eigen_json(s.eig_obs)},
            {"eig_ctl", eigen_json(s.eig_ctl)},
            {"delay_s", s.delay_s ? json(*s.delay_s) : json(nullptr)},
            {"counters", std::move(counters)}};
  if (s.r_ref) j["r_ref"] = *s.r_ref;
  return dump(j);
}

std::string encode(const Status& s) {
  json j = {{"v", kVersion}, {"state", to_string(s.state)}};
  if (s.version) j["version"] = *s.version;
  if (s.plants) j["plants"] = *s.plants;
  if (s.t_us) j["t_us"] = *s.t_us;
  return dump(j);
}

DecodeResult<Checkpoint> decode_checkpoint(std::string_view payload, const Limits& limits) {
  return decode_with<Checkpoint>(payload, limits, [&](const json& root, Checkpoint& c) {
    return checkpoint_body(root, limits, c);
  });
}

std::string encode(const Checkpoint& c) {
  json hist = json::array();
  for (const Checkpoint::Entry& h : c.hist) {
    hist.push_back({{"t_us", h.t_us},
                    {"ch", h.ch},
                    {"y", h.y},
                    {"x", h.x},
                    {"p", h.p},
                    {"e", h.e},
                    {"e_ch", h.e_ch},
                    {"T_s", h.T_s}});
  }
  const Checkpoint::Reference& r = c.ref;
  json ref = {
      {"t0_us", r.t0_us}, {"p", r.p},        {"v", r.v},           {"a", r.a},
      {"dt", r.dt},       {"acc", r.acc},    {"target", r.target}, {"mode", to_string(r.mode)},
      {"v_max", r.v_max}, {"a_max", r.a_max}};
  json cmds = json::array();
  for (const Checkpoint::Command& k : c.cmds) {
    json j = {{"seq", k.seq},
              {"ref_us", k.ref_us},
              {"effect_us", k.effect_us},
              {"u", k.u},
              {"valid_us", k.valid_us},
              {"on_arrival", k.on_arrival},
              {"state", kCommandStates[static_cast<int>(k.state)]}};
    if (k.horizon) j["horizon"] = {{"dt_us", k.horizon->dt_us}, {"u", k.horizon->u}};
    cmds.push_back(std::move(j));
  }
  json j = {{"v", kVersion},           {"t_us", c.t_us},         {"seq", c.seq},
            {"meas_seq", c.meas_seq},  {"shift_us", c.shift_us}, {"T_s", c.T_s},
            {"hist", std::move(hist)}, {"ref", std::move(ref)},  {"cmds", std::move(cmds)}};
  if (c.delay) {
    j["delay"] = {{"offset_us", c.delay->offset_us},
                  {"uplink_us", c.delay->uplink_us},
                  {"loop_us", c.delay->loop_us}};
  }
  return dump(j);
}

const char* to_string(Target::Mode mode) noexcept {
  return mode == Target::Mode::kVelocity ? "velocity" : "position";
}

const char* to_string(Status::State state) noexcept {
  return state == Status::State::kOffline ? "offline" : "online";
}

}  // namespace aemc::proto
