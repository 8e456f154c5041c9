// ControllerUnit: validation, ESO steps with replay, prediction and the command.
#include "aemc/control/controller_unit.h"

#include "small_kernels.h"

#include <cmath>
#include <vector>
#include <sstream>
#include <stdexcept>

namespace aemc::control {

void Counters::ForEach(const std::function<void(const char*, std::uint64_t)>& f) const {
  f("accepted", accepted);
  f("late_replayed", late_replayed);
  f("rejected_non_finite", rejected_non_finite);
  f("rejected_wrong_size", rejected_wrong_size);
  f("rejected_unknown_channel", rejected_unknown_channel);
  f("rejected_stamp", rejected_stamp);
  f("rejected_interval_long", rejected_interval_long);
  f("too_old", too_old);
  f("duplicates", duplicates);
  f("rejected_no_gains", rejected_no_gains);
  f("resyncs", resyncs);
  f("eso_clamped", eso_clamped);
  f("control_clamped", control_clamped);
  f("eq14_violations", eq14_violations);
  f("placement_failures", placement_failures);
  f("commands", commands);
  f("saturated", saturated);
  f("confirms_unknown", confirms_unknown);
  f("echo_replays", echo_replays);
  f("filter_fallbacks", filter_fallbacks);
}

namespace {

ControllerConfig Validated(const ControllerConfig& c) {
  auto fail = [](const std::string& s) { throw std::invalid_argument(s); };
  const auto& lim = c.interval;
  if (!(std::isfinite(lim.min_interval_s) && lim.min_interval_s >= 0.0)) {
    std::ostringstream os;
    os << "interval.min_interval_s = " << lim.min_interval_s << ": must be finite and >= 0";
    fail(os.str());
  }
  if (!(std::isfinite(lim.max_interval_s) && lim.max_interval_s > lim.min_interval_s)) {
    std::ostringstream os;
    os << "interval.max_interval_s = " << lim.max_interval_s << ": must be finite and > "
       << "min_interval_s = " << lim.min_interval_s;
    fail(os.str());
  }
  if (c.channel_rows.empty()) fail("channel_rows: at least one sensor channel is needed");
  for (std::size_t i = 0; i < c.channel_rows.size(); ++i) {
    if (c.channel_rows[i] < 0 || c.channel_rows[i] >= c.model.ny) {
      fail("channel_rows[" + std::to_string(i) + "] = " + std::to_string(c.channel_rows[i]) +
           ": allowed 0.." + std::to_string(c.model.ny - 1));
    }
  }
  if (!c.channel_sizes.empty() && c.channel_sizes.size() != c.channel_rows.size()) {
    fail("channel_sizes: " + std::to_string(c.channel_sizes.size()) + " entries for " +
         std::to_string(c.channel_rows.size()) + " channels");
  }
  for (std::size_t i = 0; i < c.channel_sizes.size(); ++i) {
    const int rows = c.channel_sizes[i];
    if (rows < 1 || rows > c.model.ny - c.channel_rows[i]) {
      fail("channel_sizes[" + std::to_string(i) + "] = " + std::to_string(rows) + ": allowed 1.." +
           std::to_string(c.model.ny - c.channel_rows[i]) + " (rows " +
           std::to_string(c.channel_rows[i]) + ".. of C)");
    }
  }
  if (c.history_capacity < 2 || c.history_capacity > 4096) {
    fail("history_capacity = " + std::to_string(c.history_capacity) + ": allowed 2..4096");
  }
  if (c.command_capacity < 2 || c.command_capacity > 4096) {
    fail("command_capacity = " + std::to_string(c.command_capacity) + ": allowed 2..4096");
  }
  if (c.resync_after_rejects < 0) {
    fail("resync_after_rejects = " + std::to_string(c.resync_after_rejects) + ": must be >= 0");
  }
  if (c.safe_command.size() != 0 &&
      (c.safe_command.size() != c.model.nu || !c.safe_command.allFinite())) {
    fail("safe_command: must have " + std::to_string(c.model.nu) + " finite entries");
  }
  if (c.end_of_horizon != EndOfHorizon::kHold && c.end_of_horizon != EndOfHorizon::kRamp &&
      c.end_of_horizon != EndOfHorizon::kSafe) {
    fail("end_of_horizon = " + std::to_string(static_cast<int>(c.end_of_horizon)) +
         ": must be hold, ramp or safe");
  }
  if (c.end_ramp_us < 0 || c.end_ramp_us > 3600LL * 1000000) {
    fail("end_ramp_us = " + std::to_string(c.end_ramp_us) + ": allowed 0..3600000000");
  }
  if (c.eso.kind == EsoKind::kDynamic && c.channel_rows.size() != 1) {
    fail("eso.kind = dynamic supports exactly one sensor channel");
  }
  // Optional per-channel values: empty, or one finite positive number per channel.
  const auto per_channel = [&](const char* name, const std::vector<double>& values) {
    if (values.empty()) return;
    if (values.size() != c.channel_rows.size()) {
      fail(std::string(name) + ": " + std::to_string(values.size()) + " entries for " +
           std::to_string(c.channel_rows.size()) + " channels");
    }
    for (std::size_t i = 0; i < values.size(); ++i) {
      const double v = values[i];
      if (!(std::isfinite(v) && v > 0.0)) {
        std::ostringstream os;
        os << name << "[" << i << "] = " << v << ": must be finite and > 0";
        fail(os.str());
      }
    }
  };
  per_channel("channel_noise_density", c.channel_noise_density);
  per_channel("channel_rate_hz", c.channel_rate_hz);
  ControllerConfig out = c;
  out.eso = EsoConfigFor(c);
  return out;
}

}  // namespace

EsoConfig EsoConfigFor(const ControllerConfig& config) {
  EsoConfig e = config.eso;
  e.channels.clear();
  for (std::size_t i = 0; i < config.channel_rows.size(); ++i) {
    EsoChannel ch;
    ch.row = config.channel_rows[i];
    if (i < config.channel_sizes.size()) ch.rows = config.channel_sizes[i];
    if (i < config.channel_noise_density.size()) ch.noise_density = config.channel_noise_density[i];
    if (i < config.channel_rate_hz.size()) ch.rate_hz = config.channel_rate_hz[i];
    e.channels.push_back(ch);
  }
  return e;
}

ControllerUnit::ControllerUnit(const ControllerConfig& config)
    : config_(Validated(config)),
      eso_(config_.model, config_.eso),
      law_(config_.model, config_.law),
      reference_(config_.reference),
      history_(config_.history_capacity),
      commands_(config_.command_capacity, config_.model.nu) {
  double smax = 0.0;
  for (const auto& s : config_.eso.eigenvalues_rad_s) smax = std::max(smax, std::abs(s));
  // Eq. 14: T_i < 1 / (2 f_est) with f_est = |s|_max / (2 pi).
  eq14_limit_s_ = M_PI / smax;
  if (config_.safe_command.size() == 0) config_.safe_command = VecU::Zero(config_.model.nu);
  commands_.set_safe(config_.safe_command);
  commands_.set_end_of_horizon(config_.end_of_horizon, config_.end_ramp_us);
  more_axes_.assign(static_cast<std::size_t>(config_.model.nu - 1), reference_);
}

void ControllerUnit::Initialize(const MeasurementIn& m) {
  const int n = config_.model.n();
  HistoryEntry e;
  e.t_us = m.t_us;
  e.channel = m.channel;
  e.y = m.y(0);
  for (Eigen::Index q = 1; q < m.y.size(); ++q) e.y_more[q - 1] = m.y(q);
  e.state.x = VecX::Zero(n);
  // Start the estimate on the measured output (the first row measured by the channel).
  const int row = config_.channel_rows[static_cast<std::size_t>(m.channel)];
  const RowVecX c = config_.model.C.row(row);
  Eigen::Index j = 0;
  c.cwiseAbs().maxCoeff(&j);
  e.state.x(j) = m.y(0) / c(j);
  e.state.p = 0.0;
  e.state.e = 0.0;
  e.state.e_channel = m.channel;
  history_.Clear();
  commands_.Clear();
  dirty_from_us_ = INT64_MAX;
  history_.Insert(0, e);
  reference_.Reset(m.t_us, law_.AxisPosition(0, e.state.x));
  for (std::size_t i = 0; i < more_axes_.size(); ++i) {
    more_axes_[i].Reset(m.t_us, law_.AxisPosition(static_cast<int>(i) + 1, e.state.x));
  }
  last_T_s_ = 0.0;
}

const DiscreteModel& ControllerUnit::Discrete(std::int64_t dt_us, Discretization method) const {
  const std::uint64_t h =
      (static_cast<std::uint64_t>(dt_us) ^ (static_cast<std::uint64_t>(method) << 40)) *
      0x9E3779B97F4A7C15ull;
  const std::size_t set = static_cast<std::size_t>(h >> (64 - DiscCache::kSetBits));
  auto& ways = disc_cache_.sets[set];
  for (auto& w : ways) {
    if (w.dt_us == dt_us && w.method == method) return w.dm;
  }
  std::uint8_t& victim = disc_cache_.victim[set];
  auto& w = ways[victim];
  victim ^= 1;
  w.dt_us = dt_us;
  w.method = method;
  Discretize(config_.model, static_cast<double>(dt_us) * 1e-6, method, &w.dm);
  return w.dm;
}

void ControllerUnit::InputResponse(std::int64_t ta_us, std::int64_t tb_us, Discretization method,
                                   VecX* du) const {
  const int n = config_.model.n();
  du->setZero(n);
  commands_.ForEachPiece(ta_us, tb_us, [&](std::int64_t t0, std::int64_t t1, const double* u) {
    const DiscreteModel& dm = Discrete(t1 - t0, method);
    // Euler: eq. 3, B_i = T B summed over the pieces; ZOH: du = Phi du + Gamma u.
    internal::InputPiece(method == Discretization::kEuler ? nullptr : &dm.Phi, dm.Gamma, u, du);
  });
}

void ControllerUnit::ReplayFrom(std::int64_t t_us) {
  std::size_t i = history_.UpperBound(t_us);
  if (i == 0) i = 1;  // the first entry is the initialisation, not a step
  for (std::size_t k = i; k < history_.size(); ++k) Step(history_[k - 1], &history_[k]);
}

void ControllerUnit::Step(const HistoryEntry& prev, HistoryEntry* next) {
  const double T = static_cast<double>(next->t_us - prev.t_us) * 1e-6;
  next->T_s = T;
  const int ch_prev = prev.state.e_channel;
  const EsoGains* g = eso_cache_.Find(T, ch_prev);
  if (g == nullptr) {
    EsoGains* slot = eso_cache_.Insert(T, ch_prev);
    eso_.ComputeGains(T, ch_prev, slot);
    g = slot;
  }
  if (!g->ok) {
    ++counters_.placement_failures;
    g = &eso_gains_;  // keep the previous gains (CheckFeed refuses a step without any)
  } else if (g->T_s != eso_gains_.T_s || ch_prev != eso_gains_channel_) {
    eso_gains_ = *g;  // (a replay repeats the same gains: no copy then)
    eso_gains_channel_ = ch_prev;
  }
  counters_.eso_clamped += g->clamped > 0 ? 1 : 0;
  if (T >= eq14_limit_s_) ++counters_.eq14_violations;
  VecX du;
  InputResponse(prev.t_us, next->t_us, config_.eso.discretization, &du);
  // After InputResponse, whose own look-ups may evict cache entries.
  const DiscreteModel& dm = Discrete(next->t_us - prev.t_us, config_.eso.discretization);
  next->state = prev.state;
  eso_.Propagate(dm, *g, du, &next->state);
  const int row = config_.channel_rows[static_cast<std::size_t>(next->channel)];
  next->state.e = next->y - config_.model.C.row(row).dot(next->state.x);
  for (int q = 1; q < ChannelSize(next->channel); ++q) {
    next->state.e_more[q - 1] =
        next->y_more[q - 1] - config_.model.C.row(row + q).dot(next->state.x);
  }
  next->state.e_channel = next->channel;
}

FeedResult ControllerUnit::Feed(const MeasurementIn& m) { return Feed(m, nullptr); }

ControllerUnit::FeedPlan ControllerUnit::CheckFeed(const MeasurementIn& m) const {
  FeedPlan p;
  auto reject = [&](Status s, std::uint64_t Counters::*counter) {
    p.action = FeedPlan::kReject;
    p.status = s;
    p.counter = counter;
    return p;
  };
  if (m.channel < 0 || m.channel >= static_cast<int>(config_.channel_rows.size())) {
    return reject(Status::kUnknownChannel, &Counters::rejected_unknown_channel);
  }
  if (m.y.size() != ChannelSize(m.channel)) {
    return reject(Status::kWrongSize, &Counters::rejected_wrong_size);
  }
  if (!m.y.allFinite()) return reject(Status::kNonFinite, &Counters::rejected_non_finite);
  if (history_.empty()) {
    p.action = FeedPlan::kInitialize;
    return p;
  }
  // A timing reject that completes the run of consecutive ones means the plant clock was
  // reset: re-initialise from this measurement instead.
  const auto resync_or = [&](Status s, std::uint64_t Counters::*counter) {
    if (config_.resync_after_rejects > 0 &&
        consecutive_time_rejects_ + 1 >= config_.resync_after_rejects) {
      p.action = FeedPlan::kResync;
      return p;
    }
    reject(s, counter);
    p.time_reject = true;
    return p;
  };
  const std::int64_t newest = history_.back().t_us;
  if (m.t_us > newest) {
    const Status s = CheckInterval(newest, m.t_us, config_.interval);
    if (s == Status::kIntervalTooLong) return resync_or(s, &Counters::rejected_interval_long);
    if (s != Status::kOk) return reject(s, &Counters::rejected_stamp);
    if (eso_gains_.L.size() == 0) {
      // No placement has succeeded yet, so Step would have no previous gains to fall back on:
      // refuse the measurement if this interval's fails too. (An insert needs two entries,
      // hence an earlier successful step, so only the append can get here without gains.)
      const double T = static_cast<double>(m.t_us - newest) * 1e-6;
      const int ch = history_.back().state.e_channel;
      const EsoGains* hit = eso_cache_.Find(T, ch);
      EsoGains g;
      if (hit == nullptr) eso_.ComputeGains(T, ch, &g);
      if (!(hit != nullptr ? hit->ok : g.ok)) {
        return reject(Status::kNoGains, &Counters::rejected_no_gains);
      }
    }
    p.action = FeedPlan::kAppend;
    p.index = history_.size();
    return p;
  }
  // Late or out of order: find its place and check it against both neighbours.
  const std::size_t i = history_.UpperBound(m.t_us);
  for (std::size_t k = (i > 0 ? i - 1 : 0); k < history_.size() && k <= i; ++k) {
    if (history_[k].t_us == m.t_us && history_[k].channel == m.channel) {
      return reject(Status::kDuplicate, &Counters::duplicates);
    }
  }
  // Older than the replay buffer: a stale packet, never evidence of a restart (a burst of them
  // must not reset anything; the seq and stamp evidence is the loop's, ServerLoop).
  if (i == 0) return reject(Status::kTooOld, &Counters::too_old);
  if (CheckInterval(history_[i - 1].t_us, m.t_us, config_.interval) != Status::kOk ||
      CheckInterval(m.t_us, history_[i].t_us, config_.interval) != Status::kOk) {
    return reject(Status::kStampNotIncreasing, &Counters::rejected_stamp);
  }
  p.action = FeedPlan::kInsert;
  p.index = i;
  return p;
}

FeedResult ControllerUnit::Feed(const MeasurementIn& m, const EchoIn* echo) {
  // Check phase: nothing below this line changes state until the verdict is known.
  const FeedPlan plan = CheckFeed(m);
  FeedResult r;
  switch (plan.action) {
    case FeedPlan::kReject:
      ++(counters_.*plan.counter);
      if (plan.time_reject) ++consecutive_time_rejects_;
      r.status = plan.status;
      return r;
    case FeedPlan::kInitialize:
      Initialize(m);
      ++counters_.accepted;
      return r;
    case FeedPlan::kResync:
      // The history is cleared: the echo refers to commands that no longer exist.
      consecutive_time_rejects_ = 0;
      ++counters_.resyncs;
      ++counters_.accepted;
      Initialize(m);
      return r;
    case FeedPlan::kAppend:
    case FeedPlan::kInsert:
      break;
  }
  // Commit phase.
  if (echo != nullptr && echo->in_force) {
    ConfirmApplied(echo->seq, echo->t_us, m.t_us);
  } else if (echo != nullptr) {
    dirty_from_us_ = std::min(dirty_from_us_, commands_.ConfirmNone(m.t_us));
  }
  if (dirty_from_us_ != INT64_MAX) {
    // An echo corrected the command history: redo the observer from there first.
    if (dirty_from_us_ < history_.back().t_us) {
      ReplayFrom(dirty_from_us_);
      ++counters_.echo_replays;
    }
    dirty_from_us_ = INT64_MAX;
  }
  HistoryEntry e;
  e.t_us = m.t_us;
  e.channel = m.channel;
  e.y = m.y(0);
  for (Eigen::Index q = 1; q < m.y.size(); ++q) e.y_more[q - 1] = m.y(q);
  consecutive_time_rejects_ = 0;
  ++counters_.accepted;
  if (plan.action == FeedPlan::kAppend) {
    Step(history_.back(), &e);
    history_.Insert(history_.size(), e);
    commands_.PruneBefore(history_[0].t_us);
    last_T_s_ = e.T_s;
    r.T_s = e.T_s;
    return r;
  }
  const std::size_t i = plan.index;
  Step(history_[i - 1], &e);
  const std::size_t j = history_.Insert(i, e);
  for (std::size_t k = j + 1; k < history_.size(); ++k) {
    Step(history_[k - 1], &history_[k]);
    ++r.replay_steps;
  }
  commands_.PruneBefore(history_[0].t_us);
  last_T_s_ = history_.back().T_s;
  r.T_s = history_[j].T_s;
  r.replayed = true;
  ++counters_.late_replayed;
  return r;
}

VecX ControllerUnit::estimate() const {
  if (history_.empty()) return VecX::Zero(config_.model.n());
  return history_.back().state.x;
}

bool ControllerUnit::FilteredEstimate(VecX* x) const {
  if (history_.empty()) return false;
  const HistoryEntry& h = history_.back();
  bool pending = h.state.e != 0.0 || h.state.p != 0.0;
  for (double e : h.state.e_more) pending = pending || e != 0.0;
  if (!pending) {
    *x = h.state.x;  // nothing pending (e.g. the initialisation)
    return true;
  }
  // M for the newest interval T_i: the observer's own rate, known at the stamp, and the one
  // whose gains the next step reuses when the rate is steady (then x+ propagated to the next
  // stamp is exactly the next a priori estimate). The hold is a command-side interval.
  if (!(h.T_s > 0.0) || history_.size() < 2) return false;
  const int ch = h.state.e_channel;
  // Usually the gains of the newest step itself (same T_i, one sensor channel).
  const EsoGains* g = eso_gains_.T_s == h.T_s && eso_gains_channel_ == ch
                          ? &eso_gains_
                          : eso_cache_.Find(h.T_s, ch);
  EsoGains local;
  if (g == nullptr) {
    eso_.ComputeGains(h.T_s, ch, &local);
    g = &local;
  }
  if (!g->ok) return false;
  const std::int64_t T_us = h.t_us - history_[history_.size() - 2].t_us;
  return eso_.Filter(Discrete(T_us, config_.eso.discretization), *g, h.state, x);
}

VecX ControllerUnit::filtered_estimate() const {
  VecX x = estimate();
  FilteredEstimate(&x);
  return x;
}

bool ControllerUnit::CommandEstimateAt(VecX* x) const {
  *x = estimate();
  return config_.estimate_for_command != CommandEstimate::kFiltered || FilteredEstimate(x);
}

VecX ControllerUnit::PredictTo(std::int64_t t_us) const {
  VecX x;
  CommandEstimateAt(&x);
  return PropagateTo(x, t_us);
}

VecX ControllerUnit::PropagateTo(const VecX& x, std::int64_t t_us) const {
  if (history_.empty() || t_us <= history_.back().t_us) return x;
  // Prediction is always exact (ZOH): it is model propagation, not the observer.
  const std::int64_t t0 = history_.back().t_us;
  VecX du;
  InputResponse(t0, t_us, Discretization::kZoh, &du);
  const DiscreteModel& dm =
      Discrete(t_us - t0, Discretization::kZoh);
  VecX out = x;
  internal::MulVec(dm.Phi, &out);
  out += du;
  return out;
}

CommandOut ControllerUnit::CommandAt(std::int64_t t_apply_us, double hold_s, std::uint64_t seq) {
  CommandRequest req;
  req.t_apply_us = t_apply_us;
  req.hold_s = hold_s;
  req.seq = seq;
  return CommandAt(req);
}

CommandOut ControllerUnit::CommandAt(const CommandRequest& req) {
  CommandOut out;
  if (history_.empty()) {
    out.status = Status::kNotInitialized;
    return out;
  }
  if (!std::isfinite(req.hold_s) || req.valid_us < 0) {
    out.status = Status::kNonFinite;
    return out;
  }
  if (req.horizon_steps < 0 || req.horizon_steps > kMaxHorizon ||
      (req.horizon_steps > 0 && req.horizon_dt_us <= 0)) {
    out.status = Status::kWrongSize;
    return out;
  }
  double T = req.hold_s > 0.0 ? req.hold_s : last_T_s_;
  if (!(T > 0.0)) T = config_.interval.max_interval_s;  // only one measurement so far
  out.hold_s = T;
  ControlGains g;
  if (const ControlGains* hit = law_cache_.Find(T, 0)) {
    g = *hit;
  } else {
    law_.ComputeGains(T, &g);
    *law_cache_.Insert(T, 0) = g;
  }
  if (!g.ok) {
    ++counters_.placement_failures;
    g = control_gains_;
  } else {
    control_gains_ = g;
  }
  if (g.K.size() == 0) {
    out.status = Status::kNotInitialized;
    return out;
  }
  counters_.control_clamped += g.clamped > 0 ? 1 : 0;
  VecX x0;
  if (!CommandEstimateAt(&x0)) ++counters_.filter_fallbacks;
  out.x_pred = config_.predict_to_apply ? PropagateTo(x0, req.t_apply_us) : x0;
  const auto& model = config_.model;
  // One reference per axis (ControlLaw::ReferenceState); out.ref is axis 0's.
  auto law_at = [&](std::int64_t t, const ControlGains& gains, const VecX& x, VecU* u,
                    ReferenceSample* ref_out) {
    ReferenceSample refs[kMaxInputs];
    refs[0] = reference_.At(t);
    for (std::size_t i = 0; i < more_axes_.size(); ++i) refs[i + 1] = more_axes_[i].At(t);
    VecX x_ref;
    VecU u_ref;
    law_.ReferenceState(refs, &x_ref, &u_ref);
    if (ref_out) *ref_out = refs[0];
    return law_.Command(gains, x, x_ref, u_ref, u);
  };
  out.saturated = law_at(req.t_apply_us, g, out.x_pred, &out.u, &out.ref);
  counters_.saturated += out.saturated ? 1 : 0;
  ++counters_.commands;
  CommandEntry e;
  e.seq = req.seq;
  e.ref_us = req.t_apply_us;
  e.effect_us = req.t_apply_us;
  e.on_arrival = req.on_arrival;
  e.u = out.u;
  e.valid_us = req.valid_us;
  e.horizon.resize(model.nu, req.horizon_steps);
  if (req.horizon_steps > 0) {
    // Closed-loop prediction: propagate under each command, then the law at the next step.
    const double dt = static_cast<double>(req.horizon_dt_us) * 1e-6;
    ControlGains gh;
    if (const ControlGains* hit = law_cache_.Find(dt, 0)) {
      gh = *hit;
    } else {
      law_.ComputeGains(dt, &gh);
      *law_cache_.Insert(dt, 0) = gh;
    }
    if (!gh.ok) gh = g;
    const DiscreteModel& dm = Discrete(req.horizon_dt_us, Discretization::kZoh);
    VecX x = out.x_pred;
    VecU u = out.u;
    for (int k = 0; k < req.horizon_steps; ++k) {
      internal::InputPiece(&dm.Phi, dm.Gamma, u.data(), &x);  // x = Phi x + Gamma u
      law_at(req.t_apply_us + (k + 1) * req.horizon_dt_us, gh, x, &u, nullptr);
      e.horizon.col(k) = u;
    }
    e.horizon_dt_us = req.horizon_dt_us;
  }
  out.horizon = e.horizon;
  commands_.Record(e);
  return out;
}

bool ControllerUnit::RecordCommand(std::uint64_t seq, std::int64_t t_us, const VecU& u,
                                   std::int64_t valid_us, bool on_arrival) {
  if (u.size() != config_.model.nu || !u.allFinite() || valid_us < 0) return false;
  CommandEntry e;
  e.seq = seq;
  e.ref_us = t_us;
  e.effect_us = t_us;
  e.on_arrival = on_arrival;
  e.u = u;
  e.valid_us = valid_us;
  e.horizon.resize(config_.model.nu, 0);
  commands_.Record(e);
  return true;
}

void ControllerUnit::ConfirmApplied(std::uint64_t seq, std::int64_t t_us,
                                    std::int64_t sample_t_us) {
  std::int64_t changed_unknown = INT64_MAX;
  const std::int64_t changed = commands_.Confirm(seq, t_us, sample_t_us, &changed_unknown);
  if (changed == INT64_MIN) {
    // An echo of a command no longer (or never) recorded, e.g. a predecessor's after a server
    // restart: still evidence that the newer planned ones had not taken effect.
    ++counters_.confirms_unknown;
    dirty_from_us_ = std::min(dirty_from_us_, changed_unknown);
  } else {
    dirty_from_us_ = std::min(dirty_from_us_, changed);
  }
}

void ControllerUnit::CommandNotSent(std::uint64_t seq) {
  dirty_from_us_ = std::min(dirty_from_us_, commands_.MarkLost(seq));
}

void ControllerUnit::Restart() {
  history_.Clear();
  commands_.Clear();
  dirty_from_us_ = INT64_MAX;
  consecutive_time_rejects_ = 0;
  last_T_s_ = 0.0;
  ++counters_.resyncs;
}

bool ControllerUnit::SetTarget(std::int64_t t_us, double target, TargetMode mode, int axis) {
  if (history_.empty() || axis < 0 || axis >= config_.model.nu) return false;
  if (axis == 0) return reference_.SetTarget(t_us, target, mode);
  return more_axes_[static_cast<std::size_t>(axis - 1)].SetTarget(t_us, target, mode);
}

bool ControllerUnit::SetReferenceLimits(std::int64_t t_us, const ReferenceLimits& limits) {
  if (!reference_.SetLimits(t_us, limits)) return false;
  for (ReferenceGenerator& r : more_axes_) r.SetLimits(t_us, limits);
  return true;
}

namespace {
// Worst distance from each requested eigenvalue to its nearest unused achieved one.
double SetDistance(const CVecX& achieved, const CVecX& requested) {
  std::vector<bool> used(static_cast<std::size_t>(achieved.size()), false);
  double worst = 0.0;
  for (Eigen::Index i = 0; i < requested.size(); ++i) {
    double best = 1e300;
    Eigen::Index bj = -1;
    for (Eigen::Index j = 0; j < achieved.size(); ++j) {
      const double d = std::abs(achieved(j) - requested(i));
      if (!used[static_cast<std::size_t>(j)] && d < best) {
        best = d;
        bj = j;
      }
    }
    if (bj >= 0) used[static_cast<std::size_t>(bj)] = true;
    worst = std::max(worst, best);
  }
  return worst;
}
}  // namespace

ControllerUnit::EigenReport ControllerUnit::ReportEigenvalues() const {
  EigenReport r;
  const int nc = config_.model.nc;
  if (eso_gains_.T_s > 0.0) {
    DiscreteModel dm;
    Discretize(config_.model, eso_gains_.T_s, config_.eso.discretization, &dm);
    const int ch = eso_gains_channel_ >= 0 ? eso_gains_channel_ : 0;
    r.eso_requested = eso_eigenvalues();
    r.eso_achieved = Eigenvalues(eso_.ErrorMatrix(dm, eso_gains_, ch));
    r.eso_max_error = SetDistance(r.eso_achieved, r.eso_requested);
  }
  if (control_gains_.T_s > 0.0 && control_gains_.K.cols() == nc) {
    DiscreteModel dm;
    Discretize(config_.model, control_gains_.T_s, config_.law.discretization, &dm);
    const MatX cl = dm.Phi.topLeftCorner(nc, nc) - dm.Gamma.topRows(nc) * control_gains_.K;
    r.control_requested = control_eigenvalues();
    r.control_achieved = Eigenvalues(cl);
    r.control_max_error = SetDistance(r.control_achieved, r.control_requested);
  }
  return r;
}

CVecX ControllerUnit::eso_eigenvalues() const {
  CVecX l = eso_gains_.gamma;
  l.array() += 1.0;
  return l;
}

CVecX ControllerUnit::control_eigenvalues() const {
  CVecX l = control_gains_.gamma;
  l.array() += 1.0;
  return l;
}

}  // namespace aemc::control
