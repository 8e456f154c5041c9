// Strict JSON readers for the plant library configs: every error names the field path.
#include "aemc/plant/json_config.h"

#include <cmath>
#include <limits>
#include <nlohmann/json.hpp>
#include <set>
#include <stdexcept>

#include "validate.h"

namespace aemc::plant {

namespace {

using nlohmann::json;

std::string show(const json& v) {
  std::string s = v.dump();
  if (s.size() > 60) s = s.substr(0, 57) + "...";
  return s;
}

/// Reads members of one JSON object, remembering which keys were used so that unknown ones
/// can be reported.
class ObjectReader {
 public:
  ObjectReader(const json& j, std::string field) : j_(j), field_(std::move(field)) {
    if (!j_.is_object()) detail::fail(field_, show(j_), "must be a JSON object");
  }

  std::string path(const std::string& key) const { return field_ + "." + key; }

  const json* find(const std::string& key) {
    known_.insert(key);
    const auto it = j_.find(key);
    return it == j_.end() ? nullptr : &*it;
  }

  void number(const std::string& key, double& out) {
    if (const json* v = find(key)) {
      if (!v->is_number()) detail::fail(path(key), show(*v), "must be a number");
      out = v->get<double>();
    }
  }

  void int64(const std::string& key, std::int64_t& out) {
    if (const json* v = find(key)) out = to_int64(path(key), *v);
  }

  void integer(const std::string& key, int& out) {
    if (const json* v = find(key)) {
      const std::int64_t x = to_int64(path(key), *v);
      if (x < std::numeric_limits<int>::min() || x > std::numeric_limits<int>::max()) {
        detail::fail(path(key), show(*v), "is outside the range of int");
      }
      out = static_cast<int>(x);
    }
  }

  void size(const std::string& key, std::size_t& out) {
    if (const json* v = find(key)) {
      const std::int64_t x = to_int64(path(key), *v);
      if (x < 0) detail::fail(path(key), show(*v), "must not be negative");
      out = static_cast<std::size_t>(x);
    }
  }

  void uint64(const std::string& key, std::uint64_t& out) {
    if (const json* v = find(key)) {
      if (v->is_number_unsigned()) {
        out = v->get<std::uint64_t>();
      } else if (v->is_number_integer() && v->get<std::int64_t>() >= 0) {
        out = static_cast<std::uint64_t>(v->get<std::int64_t>());
      } else {
        detail::fail(path(key), show(*v), "must be a non-negative integer");
      }
    }
  }

  void boolean(const std::string& key, bool& out) {
    if (const json* v = find(key)) {
      if (!v->is_boolean()) detail::fail(path(key), show(*v), "must be true or false");
      out = v->get<bool>();
    }
  }

  /// The string at key, or nullopt if absent.
  std::optional<std::string> string(const std::string& key) {
    if (const json* v = find(key)) {
      if (!v->is_string()) detail::fail(path(key), show(*v), "must be a string");
      return v->get<std::string>();
    }
    return std::nullopt;
  }

  void numbers(const std::string& key, std::vector<double>& out) {
    if (const json* v = find(key)) {
      if (!v->is_array()) detail::fail(path(key), show(*v), "must be an array of numbers");
      out.clear();
      for (std::size_t i = 0; i < v->size(); ++i) {
        const json& x = (*v)[i];
        if (!x.is_number()) {
          detail::fail(path(key) + "[" + std::to_string(i) + "]", show(x), "must be a number");
        }
        out.push_back(x.get<double>());
      }
    }
  }

  /// Throws for the first key that no accessor asked for.
  void finish() const {
    for (auto it = j_.begin(); it != j_.end(); ++it) {
      if (known_.count(it.key()) == 0) {
        std::string allowed;
        for (const std::string& k : known_) allowed += (allowed.empty() ? "" : ", ") + k;
        throw std::invalid_argument(path(it.key()) +
                                    " is not a known setting (allowed: " + allowed + ")");
      }
    }
  }

 private:
  static std::int64_t to_int64(const std::string& p, const json& v) {
    if (v.is_number_unsigned()) {
      const std::uint64_t u = v.get<std::uint64_t>();
      if (u > static_cast<std::uint64_t>(std::numeric_limits<std::int64_t>::max())) {
        detail::fail(p, show(v), "is too large");
      }
      return static_cast<std::int64_t>(u);
    }
    if (v.is_number_integer()) return v.get<std::int64_t>();
    if (v.is_number_float()) {
      const double d = v.get<double>();
      if (std::isfinite(d) && d == std::floor(d) && std::fabs(d) < 9.0e18) {
        return static_cast<std::int64_t>(d);
      }
    }
    detail::fail(p, show(v), "must be an integer");
  }

  const json& j_;
  std::string field_;
  std::set<std::string> known_;
};

template <typename Term, typename ReadTerm>
void read_terms(ObjectReader& r, const std::string& key, std::vector<Term>& out,
                ReadTerm read_term) {
  const json* v = r.find(key);
  if (v == nullptr) return;
  if (!v->is_array()) detail::fail(r.path(key), show(*v), "must be an array");
  out.clear();
  for (std::size_t i = 0; i < v->size(); ++i) {
    ObjectReader tr((*v)[i], r.path(key) + "[" + std::to_string(i) + "]");
    Term t;
    read_term(tr, t);
    tr.finish();
    out.push_back(t);
  }
}

NoisePowerMode read_noise_mode(ObjectReader& r, NoisePowerMode def) {
  const auto text = r.string("noise_power_mode");
  if (!text) return def;
  const auto mode = parse_noise_power_mode(*text);
  if (!mode) {
    detail::fail(r.path("noise_power_mode"), "\"" + *text + "\"",
                 "is not one of: band_limited, variance");
  }
  return *mode;
}

DisturbanceProfile read_disturbance(const json& j, const std::string& field) {
  DisturbanceProfile d;
  ObjectReader r(j, field);
  read_terms(r, "steps", d.steps, [](ObjectReader& tr, StepTerm& t) {
    tr.number("t0_s", t.t0_s);
    tr.number("amplitude", t.amplitude);
  });
  read_terms(r, "ramps", d.ramps, [](ObjectReader& tr, RampTerm& t) {
    tr.number("t0_s", t.t0_s);
    tr.number("slope_per_s", t.slope_per_s);
  });
  read_terms(r, "sinusoids", d.sinusoids, [](ObjectReader& tr, SinusoidTerm& t) {
    tr.number("amplitude", t.amplitude);
    tr.number("freq_hz", t.freq_hz);
    tr.number("phase_rad", t.phase_rad);
  });
  r.finish();
  return d;
}

}  // namespace

DisturbanceProfile disturbance_from_json(const json& j, const std::string& field) {
  DisturbanceProfile d = read_disturbance(j, field);
  d.validate(field);
  return d;
}

MassPlantConfig mass_plant_config_from_json(const json& j, const std::string& field) {
  MassPlantConfig c;
  ObjectReader r(j, field);
  r.number("mass_kg", c.mass_kg);
  r.number("p0_m", c.p0_m);
  r.number("v0_m_s", c.v0_m_s);
  r.number("actuator_noise_power", c.actuator_noise_power);
  r.int64("actuator_noise_step_us", c.actuator_noise_step_us);
  r.number("sensor_noise_power", c.sensor_noise_power);
  r.int64("sample_period_us", c.sample_period_us);
  c.noise_power_mode = read_noise_mode(r, c.noise_power_mode);
  r.int64("substep_us", c.substep_us);
  if (const json* d = r.find("disturbance"))
    c.disturbance = read_disturbance(*d, r.path("disturbance"));
  r.uint64("seed", c.seed);
  r.finish();
  c.validate(field);
  return c;
}

RotaryPlantConfig rotary_plant_config_from_json(const json& j, const std::string& field) {
  RotaryPlantConfig c;
  ObjectReader r(j, field);
  r.number("inertia_kg_m2", c.inertia_kg_m2);
  r.number("theta0_rad", c.theta0_rad);
  r.number("omega0_rad_s", c.omega0_rad_s);
  r.number("encoder_step_rad", c.encoder_step_rad);
  r.integer("timer_bits", c.timer_bits);
  r.int64("timer_base_us", c.timer_base_us);
  r.int64("longest_wait_us", c.longest_wait_us);
  r.number("actuator_noise_power", c.actuator_noise_power);
  r.int64("actuator_noise_step_us", c.actuator_noise_step_us);
  c.noise_power_mode = read_noise_mode(r, c.noise_power_mode);
  r.int64("substep_us", c.substep_us);
  if (const json* d = r.find("disturbance"))
    c.disturbance = read_disturbance(*d, r.path("disturbance"));
  r.uint64("seed", c.seed);
  r.finish();
  c.validate(field);
  return c;
}

LinkConfig link_config_from_json(const json& j, const std::string& field) {
  LinkConfig c;
  ObjectReader r(j, field);
  r.number("delay_s", c.delay_s);
  if (const json* jv = r.find("jitter")) {
    ObjectReader jr(*jv, r.path("jitter"));
    const auto kind_text = jr.string("kind");
    if (!kind_text) detail::fail(jr.path("kind"), "(missing)", "is required");
    const auto kind = parse_jitter_kind(*kind_text);
    if (!kind) {
      detail::fail(jr.path("kind"), "\"" + *kind_text + "\"",
                   "is not one of: none, uniform, normal, pareto");
    }
    c.jitter.kind = *kind;
    switch (*kind) {
      case JitterKind::kNone:
        break;
      case JitterKind::kUniform:
        jr.number("max_s", c.jitter.max_s);
        break;
      case JitterKind::kNormal:
        jr.number("mean_s", c.jitter.mean_s);
        jr.number("sigma_s", c.jitter.sigma_s);
        break;
      case JitterKind::kPareto:
        jr.number("scale_s", c.jitter.scale_s);
        jr.number("shape", c.jitter.shape);
        break;
    }
    jr.finish();
  }
  if (const json* lv = r.find("loss")) {
    ObjectReader lr(*lv, r.path("loss"));
    const auto kind_text = lr.string("kind");
    if (!kind_text) detail::fail(lr.path("kind"), "(missing)", "is required");
    const auto kind = parse_loss_kind(*kind_text);
    if (!kind) {
      detail::fail(lr.path("kind"), "\"" + *kind_text + "\"",
                   "is not one of: none, bernoulli, gilbert_elliott");
    }
    c.loss.kind = *kind;
    switch (*kind) {
      case LossKind::kNone:
        break;
      case LossKind::kBernoulli:
        lr.number("p", c.loss.p);
        break;
      case LossKind::kGilbertElliott:
        lr.number("p_good_to_bad", c.loss.p_good_to_bad);
        lr.number("p_bad_to_good", c.loss.p_bad_to_good);
        lr.number("loss_in_good", c.loss.loss_in_good);
        lr.number("loss_in_bad", c.loss.loss_in_bad);
        break;
    }
    lr.finish();
  }
  r.number("reorder_probability", c.reorder_probability);
  r.number("reorder_extra_s", c.reorder_extra_s);
  r.number("duplicate_probability", c.duplicate_probability);
  r.uint64("seed", c.seed);
  r.boolean("trace", c.trace);
  r.finish();
  c.validate(field);
  return c;
}

CommandBufferConfig command_buffer_config_from_json(const json& j, const std::string& field) {
  CommandBufferConfig c;
  ObjectReader r(j, field);
  r.size("nu", c.nu);
  r.size("max_horizon", c.max_horizon);
  r.size("max_pending", c.max_pending);
  r.numbers("safe_u", c.safe_u);
  if (const auto text = r.string("end_of_horizon")) {
    const auto rule = parse_end_of_horizon(*text);
    if (!rule) {
      detail::fail(r.path("end_of_horizon"), "\"" + *text + "\"",
                   "is not one of: hold, ramp, safe");
    }
    c.end_of_horizon = *rule;
  }
  r.int64("ramp_us", c.ramp_us);
  r.finish();
  c.validate(field);
  return c;
}

void from_json(const json& j, DisturbanceProfile& out) { out = disturbance_from_json(j); }
void from_json(const json& j, MassPlantConfig& out) { out = mass_plant_config_from_json(j); }
void from_json(const json& j, RotaryPlantConfig& out) { out = rotary_plant_config_from_json(j); }
void from_json(const json& j, LinkConfig& out) { out = link_config_from_json(j); }
void from_json(const json& j, CommandBufferConfig& out) {
  out = command_buffer_config_from_json(j);
}

}  // namespace aemc::plant
