// ControllerUnit::Snapshot() and Restore(): a session's state as values, checked before use.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>
#include <utility>

#include "aemc/control/checkpoint.h"
#include "aemc/control/controller_unit.h"

namespace aemc::control {

const char* to_string(RestoreError e) noexcept {
  switch (e) {
    case RestoreError::kOk:
      return "ok";
    case RestoreError::kWrongSize:
      return "wrong_size";
    case RestoreError::kNonFinite:
      return "non_finite";
    case RestoreError::kOutOfRange:
      return "out_of_range";
    case RestoreError::kOrder:
      return "order";
    case RestoreError::kStale:
      return "stale";
    case RestoreError::kFuture:
      return "future";
  }
  return "?";
}

namespace {

RestoreResult Refuse(RestoreError e, std::string field, std::string detail) {
  return RestoreResult{e, std::move(field), std::move(detail)};
}

std::string Num(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.17g", v);
  return buf;
}

// The whole-checkpoint checks against the unit's configuration; kOk or the first violation.
RestoreResult Check(const UnitCheckpoint& cp, const ControllerConfig& c, std::int64_t now_us) {
  const int n = c.model.n();
  const int nu = c.model.nu;
  const int channels = static_cast<int>(c.channel_rows.size());
  const std::size_t nh = cp.history.size();
  // The checkpoint carries one reference plan: the other axes of a multi-input model would
  // start from rest, a partial warm start (multi-axis checkpoints are not done yet).
  if (nu > 1) {
    return Refuse(RestoreError::kWrongSize, "ref",
                  "one reference plan for a model of " + std::to_string(nu) +
                      " inputs: checkpoints of multi-input plants are not supported yet");
  }
  // The checkpoint's wire form (proto/schemas/checkpoint.schema.json) carries one y and one
  // innovation per entry: a channel of several rows would lose the others.
  for (std::size_t i = 0; i < c.channel_sizes.size(); ++i) {
    if (c.channel_sizes[i] > 1) {
      return Refuse(RestoreError::kWrongSize, "history",
                    "sensor channel " + std::to_string(i) + " measures " +
                        std::to_string(c.channel_sizes[i]) +
                        " rows: checkpoints of multi-row sensor channels are not supported yet");
    }
  }
  if (nh < 1 || nh > kCheckpointHistory || nh > c.history_capacity) {
    return Refuse(RestoreError::kWrongSize, "history",
                  std::to_string(nh) + " entries, expected 1.." +
                      std::to_string(std::min(kCheckpointHistory, c.history_capacity)));
  }
  for (std::size_t i = 0; i < nh; ++i) {
    const HistoryEntry& h = cp.history[i];
    const std::string f = "history[" + std::to_string(i) + "]";
    if (h.channel < 0 || h.channel >= channels) {
      return Refuse(RestoreError::kOutOfRange, f + ".ch",
                    std::to_string(h.channel) + " is not a channel (0.." +
                        std::to_string(channels - 1) + ")");
    }
    if (h.state.e_channel < 0 || h.state.e_channel >= channels) {
      return Refuse(RestoreError::kOutOfRange, f + ".e_ch",
                    std::to_string(h.state.e_channel) + " is not a channel");
    }
    if (h.state.x.size() != n) {
      return Refuse(
          RestoreError::kWrongSize, f + ".x",
          std::to_string(h.state.x.size()) + " states, the model has " + std::to_string(n));
    }
    if (!h.state.x.allFinite()) return Refuse(RestoreError::kNonFinite, f + ".x", "not finite");
    const std::pair<const char*, double> nums[] = {
        {".y", h.y}, {".p", h.state.p}, {".e", h.state.e}, {".T_s", h.T_s}};
    for (const auto& [name, v] : nums) {
      if (!std::isfinite(v)) return Refuse(RestoreError::kNonFinite, f + name, Num(v));
    }
    if (h.T_s < 0.0) return Refuse(RestoreError::kOutOfRange, f + ".T_s", Num(h.T_s) + " < 0");
    if (i > 0 && h.t_us <= cp.history[i - 1].t_us) {
      return Refuse(RestoreError::kOrder, f + ".t_us",
                    std::to_string(h.t_us) + " not after the previous entry's " +
                        std::to_string(cp.history[i - 1].t_us));
    }
  }
  if (!std::isfinite(cp.last_T_s) || cp.last_T_s < 0.0) {
    return Refuse(std::isfinite(cp.last_T_s) ? RestoreError::kOutOfRange : RestoreError::kNonFinite,
                  "T_s", Num(cp.last_T_s));
  }
  const ReferenceGenerator::PlanState& r = cp.reference;
  const std::pair<const char*, double> ref_nums[] = {
      {"ref.target", r.target},   {"ref.p", r.start.p},          {"ref.v", r.start.v},
      {"ref.a", r.start.a},       {"ref.dt[0]", r.seg_dt[0]},    {"ref.dt[1]", r.seg_dt[1]},
      {"ref.dt[2]", r.seg_dt[2]}, {"ref.acc[0]", r.seg_a[0]},    {"ref.acc[1]", r.seg_a[1]},
      {"ref.acc[2]", r.seg_a[2]}, {"ref.v_max", r.limits.v_max}, {"ref.a_max", r.limits.a_max}};
  for (const auto& [name, v] : ref_nums) {
    if (!std::isfinite(v)) return Refuse(RestoreError::kNonFinite, name, Num(v));
  }
  for (int i = 0; i < 3; ++i) {
    if (r.seg_dt[i] < 0.0) {
      return Refuse(RestoreError::kOutOfRange, "ref.dt[" + std::to_string(i) + "]",
                    Num(r.seg_dt[i]) + " < 0");
    }
  }
  if (!(r.limits.v_max > 0.0) || !(r.limits.a_max > 0.0)) {
    return Refuse(RestoreError::kOutOfRange, r.limits.v_max > 0.0 ? "ref.a_max" : "ref.v_max",
                  "must be > 0");
  }
  if (cp.commands.size() > c.command_capacity) {
    return Refuse(RestoreError::kWrongSize, "cmds",
                  std::to_string(cp.commands.size()) + " commands, the history holds " +
                      std::to_string(c.command_capacity));
  }
  for (std::size_t i = 0; i < cp.commands.size(); ++i) {
    const CommandEntry& e = cp.commands[i];
    const std::string f = "cmds[" + std::to_string(i) + "]";
    if (e.u.size() != nu) {
      return Refuse(
          RestoreError::kWrongSize, f + ".u",
          std::to_string(e.u.size()) + " values, the model has nu = " + std::to_string(nu));
    }
    if (!e.u.allFinite()) return Refuse(RestoreError::kNonFinite, f + ".u", "not finite");
    if (e.horizon.cols() > 0 && (e.horizon.rows() != nu || e.horizon_dt_us <= 0)) {
      return Refuse(
          RestoreError::kWrongSize, f + ".h",
          "a horizon needs nu = " + std::to_string(nu) + " values per entry and dt_us > 0");
    }
    if (!e.horizon.allFinite()) return Refuse(RestoreError::kNonFinite, f + ".h", "not finite");
    if (e.valid_us < 0) {
      return Refuse(RestoreError::kOutOfRange, f + ".valid_us",
                    std::to_string(e.valid_us) + " < 0");
    }
  }
  const std::int64_t newest = cp.history.back().t_us;
  if (newest > now_us) {
    return Refuse(RestoreError::kFuture, "history[" + std::to_string(nh - 1) + "].t_us",
                  std::to_string(newest) + " is after now " + std::to_string(now_us));
  }
  const double age_s = static_cast<double>(now_us - newest) * 1e-6;
  if (age_s > c.interval.max_interval_s) {
    return Refuse(
        RestoreError::kStale, "history[" + std::to_string(nh - 1) + "].t_us",
        std::to_string(newest) + " is " + std::to_string(now_us - newest) +
            " us before now, beyond interval.max_interval_s = " + Num(c.interval.max_interval_s));
  }
  return RestoreResult{};
}

}  // namespace

UnitCheckpoint ControllerUnit::Snapshot() const {
  UnitCheckpoint cp;
  cp.last_T_s = last_T_s_;
  cp.reference = reference_.plan_state();
  if (history_.empty()) return cp;
  const std::size_t k = std::min(kCheckpointHistory, history_.size());
  for (std::size_t i = history_.size() - k; i < history_.size(); ++i) {
    cp.history.push_back(history_[i]);
  }
  cp.commands = commands_.Tail(cp.history.front().t_us);
  return cp;
}

RestoreResult ControllerUnit::Restore(const UnitCheckpoint& cp, std::int64_t now_us) {
  RestoreResult r = Check(cp, config_, now_us);
  if (!r.ok()) return r;
  // Commit: nothing below can fail.
  history_.Clear();
  for (const HistoryEntry& h : cp.history) history_.Insert(history_.size(), h);
  commands_.Clear();
  for (const CommandEntry& e : cp.commands) commands_.Record(e);
  reference_.SetPlanState(cp.reference);
  last_T_s_ = cp.last_T_s;
  consecutive_time_rejects_ = 0;
  dirty_from_us_ = INT64_MAX;
  // The fallback gains of a failed placement: those of the newest step and hold, as the
  // uninterrupted unit has them (both are deterministic functions of the interval).
  if (history_.size() >= 2) {
    const HistoryEntry& h = history_.back();
    const int ch = history_[history_.size() - 2].state.e_channel;
    EsoGains g;
    eso_.ComputeGains(h.T_s, ch, &g);
    if (g.ok) {
      eso_gains_ = g;
      eso_gains_channel_ = ch;
    }
  }
  if (last_T_s_ > 0.0) {
    ControlGains g;
    law_.ComputeGains(last_T_s_, &g);
    if (g.ok) control_gains_ = g;
  }
  return r;
}

}  // namespace aemc::control
