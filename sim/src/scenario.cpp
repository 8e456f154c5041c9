// Scenario parsing and the async-emc configuration derived from the common design.
#include "aemc/sim/scenario.h"

#include <cmath>
#include <stdexcept>

#include "aemc/control/certificate.h"
#include "aemc/plant/json_config.h"
#include "aemc/proto/controller_config.h"

namespace aemc::sim {

using nlohmann::json;
using proto::JsonFields;

Scenario ParseScenario(const json& j, const std::string& path) {
  JsonFields f(j, path);
  Scenario s;
  s.name = f.String("name", "scenario");
  {
    JsonFields p = f.Object("plant");
    const std::string kind = p.String("kind", "", {"mass", "rotary", "matrices"});
    if (kind.empty()) p.Fail("kind", "required: \"mass\", \"rotary\" or \"matrices\"");
    s.plant = kind == "mass"     ? PlantKind::kMass
              : kind == "rotary" ? PlantKind::kRotary
                                 : PlantKind::kMatrices;
    if (s.plant == PlantKind::kMatrices) {
      if (!p.Has("matrices")) p.Fail("matrices", "required for plant.kind = \"matrices\"");
      s.matrices = plant::linear_plant_config_from_json(p.Raw("matrices"), p.Path("matrices"));
      const Eigen::MatrixXd F = proto::ReadMatrix(p, "performance_rows");
      if (F.cols() != s.matrices.n() || F.rows() > control::kMaxInputs) {
        p.Fail("performance_rows",
               "must be 1 to " + std::to_string(control::kMaxInputs) + " rows of n = " +
                   std::to_string(s.matrices.n()) + " numbers, one per reference axis (got " +
                   std::to_string(F.rows()) + " x " + std::to_string(F.cols()) + ")");
      }
      for (Eigen::Index r = 0; r < F.rows(); ++r) {
        s.performance_rows.emplace_back();
        for (Eigen::Index k = 0; k < F.cols(); ++k) s.performance_rows.back().push_back(F(r, k));
      }
    }
    if (p.Has("mass")) s.mass = plant::mass_plant_config_from_json(p.Raw("mass"), p.Path("mass"));
    if (p.Has("rotary")) {
      s.rotary = plant::rotary_plant_config_from_json(p.Raw("rotary"), p.Path("rotary"));
    }
    p.RejectUnknown();
  }
  {
    JsonFields smp = f.Object("sampling");
    s.sample_period_us = smp.Integer("period_us", 40'000, 100, 3'600'000'000);
    s.sample_jitter_us = smp.Integer("jitter_us", 0, 0, 3'600'000'000);
    s.sampling_seed = static_cast<std::uint64_t>(smp.Integer("seed", 1, 0, INT64_MAX));
    smp.RejectUnknown();
  }
  s.mass.sample_period_us = s.sample_period_us;
  if (f.Has("uplink")) s.uplink = plant::link_config_from_json(f.Raw("uplink"), f.Path("uplink"));
  if (f.Has("sensors")) {
    if (s.plant == PlantKind::kRotary) f.Fail("sensors", "not for plant.kind = \"rotary\"");
    s.sensors = plant::sensor_specs_from_json(
        f.Raw("sensors"), f.Path("sensors"), s.uplink,
        static_cast<std::size_t>(control::kMaxOutputs),
        s.plant == PlantKind::kMatrices ? static_cast<std::size_t>(s.matrices.n()) : 0);
  } else if (s.plant == PlantKind::kMatrices) {
    f.Fail("sensors", "required for plant.kind = \"matrices\" (one C row over its state each)");
  }
  if (f.Has("downlink")) {
    s.downlink = plant::link_config_from_json(f.Raw("downlink"), f.Path("downlink"));
  }
  if (f.Has("command_buffer")) {
    s.command_buffer = plant::command_buffer_config_from_json(f.Raw("command_buffer"),
                                                              f.Path("command_buffer"));
  }
  s.plant_clock_offset_us = f.Integer("plant_clock_offset_us", 0, -(INT64_C(1) << 50),
                                      INT64_C(1) << 50);
  if (s.plant == PlantKind::kMatrices) {
    if (f.Has("design")) {
      f.Fail("design", "not for plant.kind = \"matrices\": give the controller explicitly");
    }
    if (!f.Has("controller")) {
      f.Fail("controller",
             "required for plant.kind = \"matrices\" (aemc-server's "
             "plants[i].controller)");
    }
    s.controller = proto::ParseControllerConfig(f.Raw("controller"), f.Path("controller"));
    if (s.controller.model.nu != s.matrices.nu()) {
      f.Fail("controller", "model.B has " + std::to_string(s.controller.model.nu) +
                               " inputs, the plant " + std::to_string(s.matrices.nu()));
    }
    if (static_cast<int>(s.performance_rows.size()) > s.controller.model.nu) {
      f.Fail("plant", "performance_rows: more reference axes than inputs");
    }
    if (s.sensors.size() != s.controller.channel_rows.size()) {
      f.Fail("sensors", "has " + std::to_string(s.sensors.size()) + " sensors for the " +
                            std::to_string(s.controller.channel_rows.size()) +
                            " channels of controller.channel_rows (sensor i is channel i)");
    }
    for (std::size_t i = 0; i < s.sensors.size(); ++i) {
      const int rows = 1 + static_cast<int>(s.sensors[i].more_rows.size());
      const int want = s.controller.channel_sizes.empty() ? 1 : s.controller.channel_sizes[i];
      if (rows != want) {
        f.Fail("sensors", "[" + std::to_string(i) + "] has " + std::to_string(rows) +
                              " row(s), controller channel " + std::to_string(i) + " measures " +
                              std::to_string(want) + " (controller.channel_sizes)");
      }
    }
    s.design.v_max = s.controller.reference.v_max;
    s.design.a_max = s.controller.reference.a_max;
  } else {
    JsonFields d = f.Object("design");
    s.design.model_gain = d.RequiredNumber("model_gain", 0.0, 1e9, true);
    s.design.control_bandwidth_rad_s = d.RequiredNumber("control_bandwidth_rad_s", 0.0, 1e6, true);
    s.design.observer_bandwidth_rad_s =
        d.RequiredNumber("observer_bandwidth_rad_s", 0.0, 1e6, true);
    s.design.eso = d.String("eso", "static", {"static", "dynamic"}) == "dynamic"
                       ? control::EsoKind::kDynamic
                       : control::EsoKind::kStatic;
    s.design.discretization = d.String("discretization", "zoh", {"zoh", "euler"}) == "euler"
                                  ? control::Discretization::kEuler
                                  : control::Discretization::kZoh;
    s.design.mapping = d.String("mapping", "exact", {"exact", "euler"}) == "euler"
                           ? control::EigenMapping::kEulerComplementary
                           : control::EigenMapping::kExact;
    s.design.estimate_for_command =
        d.String("estimate_for_command", "filtered", {"filtered", "predictor"}) == "predictor"
            ? control::CommandEstimate::kPredictor
            : control::CommandEstimate::kFiltered;
    s.design.gamma_max = d.Number("gamma_max", 1.0, 0.0, 2.0, true);
    s.design.gain_interval_max_s = d.Number("gain_interval_max_s", 0.0, 0.0, 3600.0);
    s.design.gain_gap_min_s = d.Number("gain_gap_min_s", 0.0, 0.0, 3600.0);
    s.design.u_max = d.Number("u_max", 1e300, 0.0, 1e300, true);
    s.design.nominal_period_s = d.Number("nominal_period_s", 0.04, 0.0, 10.0, true);
    s.design.v_max = d.Number("v_max", 1.0, 0.0, 1e9, true);
    s.design.a_max = d.Number("a_max", 1.0, 0.0, 1e9, true);
    s.design.max_interval_s = d.Number("max_interval_s", 5.0, 0.0, 3600.0, true);
    s.design.allow_uncertified = d.Boolean("allow_uncertified", false);
    if (d.Has("observer_eigenvalues_rad_s")) {
      const json& v = d.Raw("observer_eigenvalues_rad_s");
      bool ok = v.is_array() && !v.empty();
      for (std::size_t k = 0; ok && k < v.size(); ++k) {
        ok = v[k].is_number() && std::isfinite(v[k].get<double>()) && v[k].get<double>() < 0.0;
      }
      if (!ok) {
        d.Fail("observer_eigenvalues_rad_s",
               "must be a non-empty array of negative numbers (got " + v.dump() + ")");
      }
      s.design.observer_eigenvalues_rad_s = v.get<std::vector<double>>();
    }
    d.RejectUnknown();
  }
  {
    JsonFields sv = f.Object("server");
    s.server.periodic = sv.String("execution", "on_measurement", {"on_measurement", "periodic"}) ==
                        "periodic";
    s.server.period_s = sv.Number("period_s", 0.04, 0.0, 10.0, true);
    s.server.valid_us = sv.Integer("valid_us", 300'000, 1, 3'600'000'000);
    s.server.apply_margin_us = sv.Integer("apply_margin_us", 5'000, 0, 3'600'000'000);
    s.server.horizon_steps = static_cast<int>(sv.Integer("horizon_steps", 0, 0, control::kMaxHorizon));
    s.server.horizon_dt_us = sv.Integer("horizon_dt_us", 40'000, 1, 3'600'000'000);
    sv.RejectUnknown();
  }
  s.target_mode = f.String("target_mode", "position", {"position", "velocity"}) == "velocity"
                      ? control::TargetMode::kVelocity
                      : control::TargetMode::kPosition;
  if (f.Has("targets")) {
    const json& t = f.Raw("targets");
    if (!t.is_array()) f.Fail("targets", "must be an array of {\"t_s\", \"r\"}");
    double last = -1.0;
    for (std::size_t i = 0; i < t.size(); ++i) {
      JsonFields e(t[i], f.Path("targets") + "[" + std::to_string(i) + "]");
      TargetStep st;
      st.t_s = e.RequiredNumber("t_s", 0.0, 1e7);
      if (e.Has("r") && e.Raw("r").is_array()) {
        const json& r = e.Raw("r");
        const std::size_t axes = s.performance_rows.size();
        bool ok = s.plant == PlantKind::kMatrices && r.size() == axes;
        for (std::size_t k = 0; ok && k < r.size(); ++k)
          ok = r[k].is_number() && std::isfinite(r[k].get<double>());
        if (!ok) {
          e.Fail("r",
                 "an array needs plant.kind = \"matrices\" and one finite number per "
                 "performance row (" +
                     std::to_string(axes) + ") (got " + r.dump() + ")");
        }
        st.r_axes = r.get<std::vector<double>>();
        st.r = st.r_axes[0];
      } else {
        st.r = e.RequiredNumber("r", -1e12, 1e12);
        if (s.performance_rows.size() > 1) {
          e.Fail("r", "must be an array of " + std::to_string(s.performance_rows.size()) +
                          " targets, one per performance row");
        }
      }
      if (st.t_s < last) e.Fail("t_s", "targets must be in time order");
      last = st.t_s;
      e.RejectUnknown();
      s.targets.push_back(st);
    }
  }
  s.duration_s = f.Number("duration_s", 40.0, 0.0, 1e7, true);
  {
    JsonFields m = f.Object("metrics");
    s.metrics.settle_after_s = m.Number("settle_after_s", 10.0, 0.0, 1e7);
    s.metrics.settling_band = m.Number("settling_band", 0.05, 0.0, 1e9, true);
    s.metrics.divergence_limit = m.Number("divergence_limit", 100.0, 0.0, 1e12, true);
    m.RejectUnknown();
  }
  f.RejectUnknown();
  s.mass.validate(path + ".plant.mass");
  s.rotary.validate(path + ".plant.rotary");
  s.uplink.validate(path + ".uplink");
  s.downlink.validate(path + ".downlink");
  s.command_buffer.validate(path + ".command_buffer");
  try {
    control::ControllerUnit probe(EmcConfig(s));
  } catch (const std::invalid_argument& e) {
    throw std::invalid_argument(path + ".design: " + e.what());
  }
  CertifyScenario(s, path);
  return s;
}

std::string CertifyScenario(const Scenario& s, const std::string& path) {
  const control::CertificateReport rep = control::CertifyDesign(EmcConfig(s));
  if (rep.certified) return "";
  if (!s.design.allow_uncertified) throw std::invalid_argument(path + ".design: " + rep.message);
  return path + ".design: " + rep.message + " (running anyway: allow_uncertified is set)";
}

control::ControllerConfig EmcConfig(const Scenario& s) {
  control::ControllerConfig c;
  if (s.plant == PlantKind::kMatrices) {
    c = s.controller;
  } else {
    c = DesignConfig(s);
  }
  if (!s.sensors.empty() && s.plant != PlantKind::kMatrices) {
    // The sensors' rows are the model's C, sensor after sensor; channel i measures sensor i's
    // (one row, or several for a multi-row sensor). (A "matrices" plant's rows are over the
    // plant's state, the controller's C over its model's: it keeps its own.)
    const int n = c.model.n();
    int ny = 0;
    bool multi_row = false;
    for (const SensorSpec& sp : s.sensors) {
      ny += 1 + static_cast<int>(sp.more_rows.size());
      multi_row = multi_row || !sp.more_rows.empty();
    }
    c.model.ny = ny;
    c.model.C.setZero(c.model.ny, n);
    c.channel_rows.clear();
    c.channel_sizes.clear();
    c.channel_noise_density.clear();
    c.channel_rate_hz.clear();
    int row = 0;
    for (std::size_t i = 0; i < s.sensors.size(); ++i) {
      const SensorSpec& sp = s.sensors[i];
      c.channel_rows.push_back(row);
      if (multi_row) c.channel_sizes.push_back(1 + static_cast<int>(sp.more_rows.size()));
      for (std::size_t q = 0; q <= sp.more_rows.size(); ++q, ++row) {
        const std::vector<double>& r = q == 0 ? sp.c : sp.more_rows[q - 1];
        for (int k = 0; k < n && k < static_cast<int>(r.size()); ++k)
          c.model.C(row, k) = r[static_cast<std::size_t>(k)];
      }
      const double rate_hz = 1e6 / static_cast<double>(sp.period_us);
      const double sd = sp.design_noise_sd > 0.0 ? sp.design_noise_sd : 1e-9;
      c.channel_noise_density.push_back(sd * sd / rate_hz);
      c.channel_rate_hz.push_back(rate_hz);
    }
  }
  if (!s.command_buffer.safe_u.empty()) {
    c.safe_command.resize(static_cast<Eigen::Index>(s.command_buffer.safe_u.size()));
    for (std::size_t k = 0; k < s.command_buffer.safe_u.size(); ++k)
      c.safe_command(static_cast<Eigen::Index>(k)) = s.command_buffer.safe_u[k];
  }
  // The server's model of the buffer follows the simulated plant's end-of-horizon rule.
  switch (s.command_buffer.end_of_horizon) {
    case plant::EndOfHorizon::kHold:
      c.end_of_horizon = control::EndOfHorizon::kHold;
      break;
    case plant::EndOfHorizon::kRamp:
      c.end_of_horizon = control::EndOfHorizon::kRamp;
      break;
    case plant::EndOfHorizon::kSafe:
      c.end_of_horizon = control::EndOfHorizon::kSafe;
      break;
  }
  c.end_ramp_us = s.command_buffer.ramp_us;
  return c;
}

control::ControllerConfig DesignConfig(const Scenario& s) {
  const Design& d = s.design;
  control::ControllerConfig c;
  c.model = s.plant == PlantKind::kMass ? control::MakeMassModel(d.model_gain)
                                        : control::MakeRotaryModel(d.model_gain);
  c.eso.kind = d.eso;
  c.eso.discretization = d.discretization;
  c.eso.mapping.kind = d.mapping;
  c.eso.mapping.gamma_max = d.gamma_max;
  c.eso.gain_interval_max_s = d.gain_interval_max_s;
  c.eso.gain_gap_min_s = d.gain_gap_min_s;
  c.estimate_for_command = d.estimate_for_command;
  const int no = d.eso == control::EsoKind::kStatic ? 3 : 4;
  c.eso.eigenvalues_rad_s.assign(static_cast<std::size_t>(no), {-d.observer_bandwidth_rad_s, 0.0});
  if (!d.observer_eigenvalues_rad_s.empty()) {
    c.eso.eigenvalues_rad_s.clear();
    for (double v : d.observer_eigenvalues_rad_s) c.eso.eigenvalues_rad_s.emplace_back(v, 0.0);
  }
  c.law.discretization = d.discretization;
  c.law.mapping.kind = d.mapping;
  c.law.mapping.gamma_max = d.gamma_max;
  c.law.eigenvalues_rad_s.assign(2, {-d.control_bandwidth_rad_s, 0.0});
  c.law.u_min = control::VecU::Constant(1, -d.u_max);
  c.law.u_max = control::VecU::Constant(1, d.u_max);
  c.reference = control::ReferenceLimits{d.v_max, d.a_max};
  c.interval.max_interval_s = d.max_interval_s;
  return c;
}

}  // namespace aemc::sim
