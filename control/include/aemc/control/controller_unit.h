// The asynchronous EMC unit of one plant: the facade the daemon and the simulator share.
#pragma once

#include <array>
#include <cstdint>
#include <functional>
#include <vector>

#include "aemc/control/checkpoint.h"
#include "aemc/control/control_law.h"
#include "aemc/control/eso.h"
#include "aemc/control/history.h"
#include "aemc/control/reference.h"
#include "aemc/control/timing.h"

namespace aemc::control {

/// Which estimate at the newest stamp the command is computed from.
enum class CommandEstimate : std::uint8_t {
  /// A posteriori: the newest measurement's innovation folded in (ControllerUnit::
  /// filtered_estimate()), so a new sample moves the very next command.
  kFiltered,
  /// A priori, the paper's predictor form (eqs. 12, 22-25): the newest measurement counts
  /// only from the next ESO step, one sample later.
  kPredictor,
};

/// Everything that defines a unit. Set-up only: validated by the constructor.
struct ControllerConfig {
  EmbeddedModel model = MakeMassModel(50.0);
  EsoConfig eso;
  ControlLawConfig law;
  ReferenceLimits reference;
  IntervalLimits interval;
  /// Row of C measured by each sensor channel (multi-rate plants have several); with
  /// channel_sizes, the first of the channel's rows.
  std::vector<int> channel_rows = {0};
  /// Rows of C each channel measures, consecutive from channel_rows[i] (its y has that size;
  /// a channel of several rows must be the only one that sees its part of the state: rule 5
  /// of docs/config.md, Sensor channels).
  /// Empty: one row each. 1..ny, one per channel.
  std::vector<int> channel_sizes;
  /// Noise density sigma^2 / f_nominal of each channel [y unit^2 s] for the observer design
  /// (EsoConfig::channels); empty: not given (equal). Finite and > 0, one per channel.
  std::vector<double> channel_noise_density;
  /// Nominal rate of each channel [Hz] (EsoConfig::channels, rate_hz): when several channels
  /// see the whole state, their share of the fused steps and the certificate's nominal fusion
  /// cycle; empty: not given (equal rates). Finite and > 0, one per channel.
  std::vector<double> channel_rate_hz;
  std::size_t history_capacity = 64;
  std::size_t command_capacity = 256;
  /// Predict the estimate from the measurement stamp to the command's apply time through the
  /// commands already sent (architecture.md section 4). Off = async-emc-nocomp.
  bool predict_to_apply = true;
  /// Estimate the command starts from (JSON "estimate_for_command": "filtered" | "predictor").
  CommandEstimate estimate_for_command = CommandEstimate::kFiltered;
  /// After this many consecutive too-long-interval rejections the unit concludes the plant
  /// clock jumped and re-initialises from the next measurement (0 = never). Packets older than
  /// the replay buffer never count: they are stale, not a restart (ServerLoop decides restarts
  /// from seqs and stamps).
  int resync_after_rejects = 5;
  /// What the plant applies when a command's validity runs out (zeros if empty); must match
  /// the plant's configured safe command so the observer sees what the plant does.
  VecU safe_command;
  /// What the plant applies after a command's horizon ran out, and its ramp time [us] in
  /// [0, 3600 s]: must match the plant's command_buffer.end_of_horizon and ramp_us (the
  /// defaults do: a 200 ms ramp to the safe command).
  EndOfHorizon end_of_horizon = EndOfHorizon::kRamp;
  std::int64_t end_ramp_us = 200000;
};

/// The ESO configuration of a unit: config.eso with its channels (EsoConfig::channels) from
/// channel_rows and channel_noise_density. What ControllerUnit and the certificate build.
EsoConfig EsoConfigFor(const ControllerConfig& config);

/// Counters; every rejection leaves the state untouched and increments exactly one counter.
struct Counters {
  std::uint64_t accepted = 0;
  std::uint64_t late_replayed = 0;       ///< accepted out of order, history replayed
  std::uint64_t rejected_non_finite = 0;
  std::uint64_t rejected_wrong_size = 0;
  std::uint64_t rejected_unknown_channel = 0;
  std::uint64_t rejected_stamp = 0;      ///< T_i <= min (incl. a late packet too close to one)
  std::uint64_t rejected_interval_long = 0;
  std::uint64_t too_old = 0;             ///< older than the replay buffer
  std::uint64_t duplicates = 0;
  std::uint64_t rejected_no_gains = 0;   ///< ESO placement failed, no earlier gains to keep
  std::uint64_t resyncs = 0;
  std::uint64_t eso_clamped = 0;         ///< steps where the Euler clamp limited an ESO pole
  std::uint64_t control_clamped = 0;
  std::uint64_t eq14_violations = 0;     ///< T_i >= 1/(2 f_est)
  std::uint64_t placement_failures = 0;  ///< previous gains kept
  std::uint64_t commands = 0;
  std::uint64_t saturated = 0;
  std::uint64_t confirms_unknown = 0;    ///< echo of a command not in the history
  std::uint64_t echo_replays = 0;        ///< ESO replays after an echo corrected the inputs
  std::uint64_t filter_fallbacks = 0;    ///< filtered command estimate undefined, a priori used

  /// Calls f(name, value) for every counter (stable snake_case names).
  void ForEach(const std::function<void(const char*, std::uint64_t)>& f) const;
};

struct MeasurementIn {
  std::int64_t t_us = 0;  ///< sample instant, plant clock
  int channel = 0;
  VecY y;  ///< one entry per row of C the channel measures (channel_sizes)
};

struct FeedResult {
  Status status = Status::kOk;
  double T_s = 0.0;       ///< interval to the previous measurement in stamp order
  bool replayed = false;  ///< out-of-order packet folded in by replay
  int replay_steps = 0;
};

/// What to compute: the command taking effect at t_apply_us on the plant clock.
struct CommandRequest {
  std::int64_t t_apply_us = 0;
  double hold_s = 0.0;            ///< interval K is designed for; <= 0: the newest T_i
  std::uint64_t seq = 0;          ///< recorded under this seq in the command history
  std::int64_t valid_us = 0;      ///< validity after t_apply (0 = never expires)
  int horizon_steps = 0;          ///< 0..kMaxHorizon future commands, dt apart
  std::int64_t horizon_dt_us = 0; ///< > 0 when horizon_steps > 0
  /// Sent with apply_at = 0: the plant times horizon and validity from its arrival, which the
  /// echo tells (ConfirmApplied then moves the reference time too); t_apply_us is the
  /// expected arrival. Otherwise t_apply_us is the plant's reference time and an echo only
  /// moves the effect time (a late command keeps its planned horizon and expiry times).
  bool on_arrival = false;
};

struct CommandOut {
  Status status = Status::kOk;
  VecU u;                 ///< saturated command (what the plant should apply)
  HorizonMat horizon;     ///< nu x horizon_steps: the commands predicted for t_apply + k dt
  bool saturated = false;
  VecX x_pred;            ///< estimate predicted to the apply time
  ReferenceSample ref;    ///< reference at the apply time
  double hold_s = 0.0;    ///< interval K was designed for
};

class ControllerUnit {
 public:
  /// @throws std::invalid_argument with the offending field and value.
  explicit ControllerUnit(const ControllerConfig& config);

  /// The plant's echo carried by a measurement: command `seq` took effect at plant time t_us.
  struct EchoIn {
    std::uint64_t seq = 0;
    std::int64_t t_us = 0;
    /// false: the sample echoed no command, so none was in force at it (the plant was on its
    /// safe command); seq and t_us are unused.
    bool in_force = true;
  };
  /// Feeds one measurement together with its echo (nullptr: none). All checks run before
  /// anything changes: the echo is confirmed (as ConfirmApplied(seq, t_us, m.t_us)) only when
  /// the measurement is accepted, and a rejected one leaves every state untouched (counters
  /// aside). On a resync (re-initialisation after consecutive timing rejects) the echo is
  /// ignored: the command history is cleared. Never throws.
  FeedResult Feed(const MeasurementIn& m, const EchoIn* echo);
  /// Feed(m, nullptr).
  FeedResult Feed(const MeasurementIn& m);

  /// The command for `req`: the estimate predicted to the apply time (if configured), the
  /// reference there, K(hold), eq. 15 and saturation; with a horizon, the closed-loop
  /// prediction of the next commands (model propagation under the commands themselves).
  /// Recorded in the command history, so the observer and later predictions use it.
  /// kNotInitialized before the first measurement or while no control placement has succeeded
  /// (counted in placement_failures); kNonFinite/kWrongSize for a bad request.
  CommandOut CommandAt(const CommandRequest& req);
  /// Shorthand without validity or horizon.
  CommandOut CommandAt(std::int64_t t_apply_us, double hold_s, std::uint64_t seq);

  /// Records a command that someone else decided (an open-loop schedule, a fallback the plant
  /// applies): the observer and predictions use it from t_us on. Returns false (untouched) for
  /// a wrong size or a non-finite value. on_arrival as in CommandRequest.
  bool RecordCommand(std::uint64_t seq, std::int64_t t_us, const VecU& u,
                     std::int64_t valid_us = 0, bool on_arrival = false);

  /// Plant echo: command `seq` took effect at t_us and was in force at sample_t_us.
  /// Prefer Feed(m, &echo), which confirms only if the measurement is accepted. Called on its
  /// own, before Feed() of the measurement that carried the echo: if the echo shows the
  /// plant's inputs differed from what the history assumed (a command lost or late), the next
  /// Feed() first replays the observer from that time.
  void ConfirmApplied(std::uint64_t seq, std::int64_t t_us, std::int64_t sample_t_us);

  /// Command `seq` (from CommandAt or RecordCommand) was never sent: the observer and the
  /// predictions stop assuming the plant applies it (replayed from its time at the next Feed
  /// if it mattered for measurements already in).
  void CommandNotSent(std::uint64_t seq);

  /// Forgets the history and the commands (the plant restarted): the next Feed() initialises.
  /// Counted as a resync.
  void Restart();

  /// New target at plant time t_us for reference axis `axis` (0..nu-1: one per input, see
  /// ControlLaw::ReferenceState). False (untouched) if not finite, not initialised or no
  /// such axis. The limits are common to the axes.
  bool SetTarget(std::int64_t t_us, double target, TargetMode mode, int axis = 0);
  bool SetReferenceLimits(std::int64_t t_us, const ReferenceLimits& limits);

  /// A copy of what the session needs to continue (checkpoint.h); empty history when not
  /// initialised. Allocates (not for the per-measurement path).
  UnitCheckpoint Snapshot() const;
  /// Continues from `cp` (another unit's Snapshot() with the same configuration): the history,
  /// the commands, the reference plan and the interval are replaced, the counters kept; the
  /// next Feed() steps from cp's newest stamp. `now_us` is the plant time the session
  /// continues at (the stamp of the first measurement to feed next): cp must not be newer
  /// (kFuture) nor older by more than interval.max_interval_s (kStale). All checks run before
  /// anything changes: a refused checkpoint leaves the unit untouched.
  RestoreResult Restore(const UnitCheckpoint& cp, std::int64_t now_us);

  bool initialized() const { return !history_.empty(); }
  /// Stamp of the newest measurement (plant clock).
  std::int64_t last_stamp_us() const { return history_.empty() ? 0 : history_.back().t_us; }
  /// Estimate at the newest stamp (controllable states then disturbance states), a priori:
  /// the ESO's predictor-form state, which has not used the newest measurement yet (its
  /// innovation is pending for the next step).
  VecX estimate() const;
  /// A posteriori estimate at the newest stamp, x+ = x + M e (+ Mp p for the dynamic ESO)
  /// with Phi(T_i) M = L(T_i), T_i the newest interval (see eso.h, Eso::Filter): propagating
  /// it over T_i reproduces the next predictor step. estimate() where that is undefined
  /// (single measurement: equal anyway; failed placement; Phi singular).
  VecX filtered_estimate() const;
  /// The estimate the commands use (config estimate_for_command) propagated open loop
  /// through the command history to t_us.
  VecX PredictTo(std::int64_t t_us) const;
  double last_interval_s() const { return last_T_s_; }
  /// Current discrete eigenvalues lambda = 1 + gamma of the ESO and of A_c - B_c K.
  CVecX eso_eigenvalues() const;
  CVecX control_eigenvalues() const;
  /// Requested (mapped) against achieved discrete eigenvalues of the newest ESO and control
  /// gains: the achieved ones are computed from the closed-loop matrices with an eigen-solver,
  /// so this is a diagnostic (it allocates), not for the per-measurement path.
  struct EigenReport {
    CVecX eso_requested, eso_achieved, control_requested, control_achieved;
    double eso_max_error = 0.0, control_max_error = 0.0;  ///< worst |achieved - requested|
  };
  EigenReport ReportEigenvalues() const;
  const Counters& counters() const { return counters_; }
  /// The commands the observer and the predictions assume the plant applies.
  const CommandHistory& commands() const { return commands_; }
  const ControllerConfig& config() const { return config_; }
  /// Rows of C sensor channel `channel` measures: the size of its y (@pre a channel).
  int ChannelSize(int channel) const {
    return config_.channel_sizes.empty() ? 1
                                         : config_.channel_sizes[static_cast<std::size_t>(channel)];
  }
  /// Reference of axis `axis` (@pre 0 <= axis < nu).
  const ReferenceGenerator& reference(int axis = 0) const {
    return axis == 0 ? reference_ : more_axes_[static_cast<std::size_t>(axis - 1)];
  }

 private:
  // Results of pure functions of (T, key) kept for recent T: intervals repeat (fixed rates,
  // the hold, the horizon step, commands spaced like the measurements, and every step of a
  // replay), and the designs are deterministic, so a hit is bit-identical. Replaced round
  // robin; look-ups try the entry after the latest hit first, since the pieces of a
  // prediction come back in the order they were inserted.
  template <typename V, int N>
  struct TCache {
    std::array<double, N> T{};
    std::array<int, N> key{};
    std::array<V, N> value{};
    int used = 0, next = 0;
    mutable int last = 0;
    const V* Find(double t, int k) const {
      // Over the used entries only (modulo used): modulo N, a cache not yet full skipped the
      // ones before `last` and missed entries it held.
      for (int n = 0, i = used > 0 ? (last + 1) % used : 0; n < used; ++n, i = (i + 1) % used) {
        const auto j = static_cast<std::size_t>(i);
        if (T[j] == t && key[j] == k) {
          last = i;
          return &value[j];
        }
      }
      return nullptr;
    }
    V* Insert(double t, int k) {
      const auto i = static_cast<std::size_t>(next);
      last = next;
      next = (next + 1) % N;
      if (used < N) ++used;
      T[i] = t;
      key[i] = k;
      return &value[i];
    }
  };
  // Discretisations by interval in whole microseconds (every interval here is a difference of
  // plant stamps): two-way set-associative on a Fibonacci hash, O(1). A returned reference
  // stays valid until the next call.
  struct DiscCache {
    static constexpr int kSetBits = 5;
    struct Way {
      std::int64_t dt_us = -1;
      Discretization method = Discretization::kZoh;
      DiscreteModel dm;
    };
    std::array<std::array<Way, 2>, 1u << kSetBits> sets;
    std::array<std::uint8_t, 1u << kSetBits> victim{};
  };
  const DiscreteModel& Discrete(std::int64_t dt_us, Discretization method) const;
  // What Feed will do with a measurement, decided without changing anything.
  struct FeedPlan {
    enum Action : std::uint8_t { kReject, kInitialize, kResync, kAppend, kInsert };
    Action action = kReject;
    Status status = Status::kOk;
    std::uint64_t Counters::*counter = nullptr;  // the reject's counter
    bool time_reject = false;  // counts towards the resync run
    std::size_t index = 0;     // history index to insert at
  };
  FeedPlan CheckFeed(const MeasurementIn& m) const;
  void Initialize(const MeasurementIn& m);
  // One ESO step from `prev` (at prev.t_us) to measurement (t_us, ch, y).
  void Step(const HistoryEntry& prev, HistoryEntry* next);
  // Command contribution over [ta, tb], consistent with the ESO's discretisation.
  void InputResponse(std::int64_t ta_us, std::int64_t tb_us, Discretization method,
                     VecX* du) const;
  // filtered_estimate() into *x; false (x untouched) if it is undefined.
  bool FilteredEstimate(VecX* x) const;
  // The estimate for commands; false if the filtered one was asked for but undefined.
  bool CommandEstimateAt(VecX* x) const;
  // x at the newest stamp propagated open loop through the command history to t_us.
  VecX PropagateTo(const VecX& x, std::int64_t t_us) const;
  // Recomputes every history entry stamped after t_us.
  void ReplayFrom(std::int64_t t_us);

  ControllerConfig config_;
  Eso eso_;
  ControlLaw law_;
  ReferenceGenerator reference_;
  std::vector<ReferenceGenerator> more_axes_;  // axes 1..nu-1 of a multi-input model
  MeasurementHistory history_;
  CommandHistory commands_;
  Counters counters_;
  EsoGains eso_gains_;
  int eso_gains_channel_ = -1;  // sensor channel eso_gains_ was designed for
  ControlGains control_gains_;
  double last_T_s_ = 0.0;
  double eq14_limit_s_ = 0.0;
  int consecutive_time_rejects_ = 0;
  std::int64_t dirty_from_us_ = INT64_MAX;
  mutable DiscCache disc_cache_;
  TCache<EsoGains, 16> eso_cache_;  // key: sensor channel of the pending innovation
  TCache<ControlGains, 8> law_cache_;
};

}  // namespace aemc::control
