// async-emc and its ablations on ControllerUnit; linear ADRC and PID baselines at a fixed
// sample time. All are tuned from the scenario's common Design.
#include "aemc/sim/controllers.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>

#include "aemc/loop/server_loop.h"

namespace aemc::sim {

namespace {

using control::CommandOut;
using control::ControllerUnit;
using control::MeasurementIn;
using control::Status;

std::vector<std::complex<double>> ToStd(const control::CVecX& v) {
  std::vector<std::complex<double>> out;
  for (Eigen::Index i = 0; i < v.size(); ++i) out.push_back(v(i));
  return out;
}

/// Asynchronous EMC: the daemon's own loop (loop::ServerLoop), fed the typed messages the
/// simulated links deliver. Variants:
///  - kFull: real stamps, prediction to the apply time learned from the echo (this project);
///  - kNoComp: real stamps, no prediction, every command applied on arrival;
///  - kFixed: ignores stamps (every interval is the nominal period) and echoes, no prediction.
class EmcController final : public SimController {
 public:
  enum class Variant { kFull, kNoComp, kFixed };

  EmcController(const Scenario& s, Variant v) : s_(s), variant_(v), loop_(Config(s, v)) {
    loop_.StartSchedule(0);
  }

  std::string name() const override {
    switch (variant_) {
      case Variant::kFull: return "async-emc";
      case Variant::kNoComp: return "async-emc-nocomp";
      case Variant::kFixed: return "fixed-emc";
    }
    return "?";
  }

  std::optional<CmdPacket> OnMeasurement(const MeasPacket& m, std::int64_t now_us) override {
    const MeasPacket* in = &m;
    MeasPacket fixed;
    if (variant_ == Variant::kFixed) {
      // Ignore the stamps: the k-th measurement received is taken to be k nominal periods in.
      fixed = m;
      fixed.has_ticks = false;
      fixed.t_us = static_cast<std::int64_t>(received_) *
                   static_cast<std::int64_t>(std::llround(s_.design.nominal_period_s * 1e6));
      fixed.has_applied = false;  // plant-clock echo times mean nothing on that axis
      in = &fixed;
    }
    ++received_;
    CmdPacket c;
    const loop::MeasResult r = loop_.OnMeasurement(*in, now_us, now_us, &c);
    if (!r.command) return std::nullopt;
    return c;
  }

  std::optional<CmdPacket> OnTick(std::int64_t now_us) override {
    CmdPacket c;
    if (!loop_.Tick(now_us, &c)) return std::nullopt;
    return c;
  }

  void SetTarget(double r, std::int64_t now_us) override {
    loop::Target t;
    t.r = r;
    t.mode = s_.target_mode;
    loop_.SetTarget(t, now_us);
  }

  void SetTargetAxes(const std::vector<double>& r, std::int64_t now_us) override {
    loop::Target t;
    t.r = r.empty() ? 0.0 : r[0];
    t.axes = static_cast<int>(std::min<std::size_t>(r.size(), control::kMaxInputs));
    for (int i = 0; i < t.axes; ++i)
      t.r_axes[static_cast<std::size_t>(i)] = r[static_cast<std::size_t>(i)];
    t.mode = s_.target_mode;
    loop_.SetTarget(t, now_us);
  }

  Belief belief() const override {
    const control::ControllerUnit& unit = loop_.unit();
    Belief b;
    b.has_estimate = unit.initialized();
    const control::VecX x = unit.estimate();
    b.stamp_us = unit.last_stamp_us();
    b.meas_seq = loop_.newest_seq();
    b.position = x(0);
    b.rate = x(1);
    b.disturbance = x(2);
    b.last_interval_s = unit.last_interval_s();
    b.loop_delay_s = loop_.delay().loop_delay_s();
    b.eso_eigs = ToStd(unit.eso_eigenvalues());
    b.ctl_eigs = ToStd(unit.control_eigenvalues());
    return b;
  }

  std::vector<std::pair<std::string, std::uint64_t>> counters() const override {
    std::vector<std::pair<std::string, std::uint64_t>> out;
    loop_.unit().counters().ForEach([&](const char* n, std::uint64_t v) { out.emplace_back(n, v); });
    return out;
  }

  std::vector<std::vector<std::pair<std::string, std::uint64_t>>> channel_counters()
      const override {
    std::vector<std::vector<std::pair<std::string, std::uint64_t>>> out(
        static_cast<std::size_t>(loop_.channels()));
    for (int ch = 0; ch < loop_.channels(); ++ch) {
      loop_.channel_counters(ch).ForEach([&](const char* n, std::uint64_t v) {
        out[static_cast<std::size_t>(ch)].emplace_back(n, v);
      });
    }
    return out;
  }

 private:
  static loop::LoopConfig Config(const Scenario& s, Variant v) {
    loop::LoopConfig c;
    c.controller = EmcConfig(s);
    c.controller.predict_to_apply = v == Variant::kFull;
    if (s.plant == PlantKind::kRotary && v != Variant::kFixed) {
      c.timing.mode = loop::TimingConfig::Mode::kCounter;
      c.timing.counter_bits = s.rotary.timer_bits;
      c.timing.tick_s = static_cast<double>(s.rotary.timer_base_us) * 1e-6;
    }
    if (s.server.periodic) {
      c.execution.mode = loop::ExecutionConfig::Mode::kPeriodic;
      c.execution.period_s = s.server.period_s;
    }
    // The simulated rotary plant has no network and sends no echo; fixed-emc drops them.
    c.echo_evidence = s.plant != PlantKind::kRotary && v != Variant::kFixed;
    c.command.valid_us = s.server.valid_us;
    c.command.apply_margin_us = s.server.apply_margin_us;
    c.command.always_on_arrival = v != Variant::kFull;
    if (v == Variant::kFull) {
      c.command.horizon_steps = s.server.horizon_steps;
      c.command.horizon_dt_us = s.server.horizon_dt_us;
    }
    return c;
  }

  const Scenario& s_;
  Variant variant_;
  loop::ServerLoop loop_;
  std::uint64_t received_ = 0;
};

/// Common part of the fixed-sample-time baselines: the same reference profile as EMC, on the
/// controller's own clock (they ignore stamps), commands applied on arrival.
class FixedRateBase : public SimController {
 public:
  explicit FixedRateBase(const Scenario& s)
      : s_(s), ref_(control::ReferenceLimits{s.design.v_max, s.design.a_max}),
        h_(s.design.nominal_period_s), b0_(1.0 / s.design.model_gain) {}

  std::optional<CmdPacket> OnMeasurement(const MeasPacket& m, std::int64_t now_us) override {
    if (m.y.size() < 1 || !std::isfinite(m.y(0))) return std::nullopt;
    const double y = m.y(0);
    if (!started_) {
      started_ = true;
      ref_.Reset(now_us, y);
      Init(y);
      if (pending_target_) ref_.SetTarget(now_us, *pending_target_, s_.target_mode);
    } else {
      Update(y);
    }
    last_seq_ = m.seq;
    ++received_;
    if (s_.server.periodic) return std::nullopt;
    return Emit(now_us);
  }

  std::optional<CmdPacket> OnTick(std::int64_t now_us) override {
    if (!started_) return std::nullopt;
    return Emit(now_us);
  }

  void SetTarget(double r, std::int64_t now_us) override {
    if (!started_) {
      pending_target_ = r;
      return;
    }
    ref_.SetTarget(now_us, r, s_.target_mode);
  }

 protected:
  virtual void Init(double y) = 0;
  virtual void Update(double y) = 0;
  virtual double Law(const control::ReferenceSample& r) = 0;

  double Saturate(double u) const { return std::clamp(u, -s_.design.u_max, s_.design.u_max); }

  const Scenario& s_;
  control::ReferenceGenerator ref_;
  double h_;
  double b0_;
  double u_prev_ = 0.0;
  std::uint64_t received_ = 0;

 private:
  std::optional<CmdPacket> Emit(std::int64_t now_us) {
    CmdPacket c;
    c.seq = ++seq_;
    c.in_reply_to = last_seq_;
    c.t_us = now_us;
    c.apply_at_us = 0;
    c.valid_us = s_.server.valid_us;
    u_prev_ = Saturate(Law(ref_.At(now_us)));
    c.u = control::VecU::Constant(1, u_prev_);
    return c;
  }
  bool started_ = false;
  std::uint64_t seq_ = 0;
  std::uint64_t last_seq_ = 0;
  std::optional<double> pending_target_;
};

/// Linear ADRC (Gao's bandwidth parameterisation) for a double integrator y'' = b0 u + f:
/// third-order ESO with observer poles all at -w_o (beta = 3 w_o, 3 w_o^2, w_o^3), forward
/// Euler at the fixed sample time h, and u = (kp (r - z1) + kd (r' - z2) + r'' - z3) / b0 with
/// both control poles at -w_c (kp = w_c^2, kd = 2 w_c).
class Ladrc final : public FixedRateBase {
 public:
  explicit Ladrc(const Scenario& s) : FixedRateBase(s) {
    const double wo = s.design.observer_bandwidth_rad_s;
    b1_ = 3 * wo;
    b2_ = 3 * wo * wo;
    b3_ = wo * wo * wo;
    const double wc = s.design.control_bandwidth_rad_s;
    kp_ = wc * wc;
    kd_ = 2 * wc;
  }
  std::string name() const override { return "ladrc"; }
  Belief belief() const override {
    Belief b;
    b.has_estimate = received_ > 0;
    b.position = z1_;
    b.rate = z2_;
    b.disturbance = z3_ / b0_;
    b.last_interval_s = h_;
    return b;
  }

 private:
  void Init(double y) override { z1_ = y; }
  void Update(double y) override {
    const double e = y - z1_;
    const double z1 = z1_ + h_ * (z2_ + b1_ * e);
    const double z2 = z2_ + h_ * (z3_ + b2_ * e + b0_ * u_prev_);
    const double z3 = z3_ + h_ * (b3_ * e);
    z1_ = z1;
    z2_ = z2;
    z3_ = z3;
  }
  double Law(const control::ReferenceSample& r) override {
    return (kp_ * (r.p - z1_) + kd_ * (r.v - z2_) + r.a - z3_) / b0_;
  }
  double b1_, b2_, b3_, kp_, kd_;
  double z1_ = 0, z2_ = 0, z3_ = 0;
};

/// PID on the position error at the fixed sample time h, derivative on the measurement with a
/// first-order filter (time constant 1 / (10 w_c)), reference acceleration fed forward. The
/// three closed-loop poles of the nominal double integrator sit at -w_c:
/// s^3 + kd s^2 + kp s + ki = (s + w_c)^3, gains scaled by the mass.
class Pid final : public FixedRateBase {
 public:
  explicit Pid(const Scenario& s) : FixedRateBase(s) {
    const double wc = s.design.control_bandwidth_rad_s;
    kp_ = 3 * wc * wc;
    ki_ = wc * wc * wc;
    kd_ = 3 * wc;
    tf_ = 1.0 / (10.0 * wc);
  }
  std::string name() const override { return "pid"; }
  Belief belief() const override {
    Belief b;
    b.has_estimate = false;
    b.last_interval_s = h_;
    return b;
  }

 private:
  void Init(double y) override {
    y_ = y;
    dy_ = 0.0;
  }
  void Update(double y) override {
    const double raw = (y - y_) / h_;
    dy_ += (h_ / (tf_ + h_)) * (raw - dy_);
    y_ = y;
    pending_integral_ = true;
  }
  double Law(const control::ReferenceSample& r) override {
    const double e = r.p - y_;
    if (pending_integral_) {
      integral_ += h_ * e;
      pending_integral_ = false;
    }
    return (r.a + kp_ * e + ki_ * integral_ + kd_ * (r.v - dy_)) / b0_;
  }
  double kp_, ki_, kd_, tf_;
  double y_ = 0, dy_ = 0, integral_ = 0;
  bool pending_integral_ = false;
};

}  // namespace

const std::vector<std::string>& ControllerNames() {
  static const std::vector<std::string> names = {"async-emc", "async-emc-nocomp", "fixed-emc",
                                                 "ladrc", "pid"};
  return names;
}

std::unique_ptr<SimController> MakeController(const std::string& name, const Scenario& s) {
  if (!s.sensors.empty() && name != "async-emc" && name != "async-emc-nocomp") {
    throw std::invalid_argument("--controller: \"" + name +
                                "\" takes one sensor; a scenario with \"sensors\" runs "
                                "async-emc or async-emc-nocomp");
  }
  if (name == "async-emc") return std::make_unique<EmcController>(s, EmcController::Variant::kFull);
  if (name == "async-emc-nocomp") {
    return std::make_unique<EmcController>(s, EmcController::Variant::kNoComp);
  }
  if (name == "fixed-emc") {
    return std::make_unique<EmcController>(s, EmcController::Variant::kFixed);
  }
  if (name == "ladrc") return std::make_unique<Ladrc>(s);
  if (name == "pid") return std::make_unique<Pid>(s);
  std::string known;
  for (const auto& n : ControllerNames()) known += (known.empty() ? "" : ", ") + n;
  throw std::invalid_argument("--controller: unknown controller \"" + name + "\" (known: " +
                              known + ")");
}

}  // namespace aemc::sim
