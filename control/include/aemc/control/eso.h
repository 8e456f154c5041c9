// Time-adaptive extended state observer: static feedback (eq. 12) or dynamic noise feedback
// (eqs. 13, 22-27), gains recomputed for every interval T_i.
#pragma once

#include <memory>
#include <vector>

#include "aemc/control/discretize.h"
#include "aemc/control/model.h"
#include "aemc/control/poles.h"

namespace aemc::control {

enum class EsoKind : std::uint8_t {
  kStatic,   ///< x+ = Phi x + Gamma u + L e, eig(Phi - L c) placed (n eigenvalues)
  kDynamic,  ///< 4-state (position, rate, disturbance, p) with noise-estimator state p
};

/// One sensor channel of the observer design (ControllerUnit fills them from
/// ControllerConfig::channel_rows and channel_noise_density).
struct EsoChannel {
  int row = 0;  ///< row of C the channel measures (its first, with several rows)
  /// Measurement noise density sigma^2 / f_nominal [y unit^2 s], > 0; 0: not given (all
  /// channels then count as equally good).
  double noise_density = 0.0;
  /// Nominal rate [Hz], > 0; 0: not given (all channels then count as equally frequent). Used
  /// only when several channels see the whole state: their share of the fused steps.
  double rate_hz = 0.0;
  /// Rows of C the channel measures, consecutive from `row` (its y has this size), at most 3.
  /// All of them are corrected at each of its measurements, one gain column per row (rule 5 of
  /// docs/config.md): rows that see strictly nested parts of the state get the rule-2 design of
  /// one-row channels, others are stacked and placed together. It must be the only channel that
  /// sees its part of the state.
  int rows = 1;  // (last: EsoChannel{row, density, rate} stays the aggregate it was)
};

struct EsoConfig {
  EsoKind kind = EsoKind::kStatic;
  Discretization discretization = Discretization::kZoh;
  EigenMapConfig mapping;
  /// Continuous observer eigenvalues [rad/s]: n of them (static), n + 1 (dynamic).
  ContinuousEigenvalues eigenvalues_rad_s;
  /// Loss-aware gains (0 = off, the paper: eigenvalues mapped at every T). An interval T
  /// longer than this (lost samples) gets gains placed for the model over T with the per-step
  /// eigenvalues mapped at T_c (lambda = exp(s T_c) for the exact mapping) instead of at T:
  /// the sample after a burst of losses is corrected as much as a regular sample, not trusted
  /// for the whole gap (lambda -> 0, near deadbeat, its noise weighted several times). The
  /// error dynamics over a long interval still have the requested (T_c) eigenvalues, so a
  /// frozen long interval stays stable (the design certificate holds). Set it above the
  /// plant's regular sampling interval (e.g. 1.5 periods), not for plants whose rate varies by
  /// design.
  double gain_interval_max_s = 0.0;
  /// With gain_interval_max_s on: the loss-aware gains apply only to intervals longer than
  /// this (0 = every interval longer than T_c). Set between two and three periods, intervals
  /// of one lost sample keep the paper's gains (placed at T): under independent losses those
  /// single gaps dominate and the loss-aware gains on them cost tracking (docs/results.md),
  /// while bursts of two or more are what over-weights one noisy sample. No effect while
  /// gain_interval_max_s is 0 (off).
  double gain_gap_min_s = 0.0;
  /// Sensor channels (static ESO). Empty: one channel per row of C, each placing all n
  /// eigenvalues alone (the paper's one-sensor design per row). Given: one design for all of
  /// them (docs/config.md, "Sensor channels"): a channel that sees the whole state places all
  /// n eigenvalues (the paper's design, the special case of one channel); channels that see
  /// only part of it (a rate sensor: the position is not observable from it) each place the
  /// block of eigenvalues of the part they are the first to see, in the order of the list:
  /// the first eigenvalues go to the channels that see the fewest states. Channels that see
  /// the same part share its eigenvalues, each scaled by (R_best / R)^(1 / 2k) with R its
  /// noise density and k the block size (the bandwidth of a steady-state Kalman filter of a
  /// k-integrator chain). Several channels that see the whole state are one fused design
  /// instead: the stacked pair (Phi, [c_1; c_2; ...]) placed with all n eigenvalues by
  /// multi-output placement (the dual of PlaceStateFeedbackMulti) for the interval T / w with
  /// w the channel's share of the steps (rate / sum of rates), each channel taking its
  /// column, so that the error dynamics averaged over the fusion cycle are the placed ones
  /// (docs/config.md, rule 4). A channel of several rows (EsoChannel::rows): rule 5.
  /// @see Eso::channel_block
  std::vector<EsoChannel> channels;
};

/// Gains for one interval.
struct EsoGains {
  double T_s = 0.0;
  VecX L;           ///< n, injection of the innovation e into x
  /// n x (rows - 1): injection of the innovations of a multi-row channel's further rows
  /// (EsoState::e_more); 0 columns for a one-row channel.
  MatXY L_more;
  VecX Lp;          ///< n, injection of p into x (dynamic only, else zero)
  double beta = 0;  ///< p+ = (1 - beta) p + e (dynamic only)
  CVecX gamma;      ///< complementary discrete eigenvalues used
  int clamped = 0;  ///< how many of them the Euler clamp limited
  bool ok = false;  ///< false if placement failed (pair numerically unobservable)
};

/// Observer state between measurements. `e` is the innovation of the last measurement, to be
/// injected over the next interval (predictor form, as eqs. 22-25).
struct EsoState {
  VecX x;      ///< n, estimate at the last measurement stamp (a priori wrt that measurement)
  double p = 0.0;
  double e = 0.0;
  int e_channel = 0;  ///< sensor channel that produced e (its row: Eso::channel_row)
  /// Innovations of that channel's further rows (a multi-row channel; zero otherwise).
  double e_more[kMaxOutputs - 1] = {};
};

/// The ESO as a pure function of (config, model): state lives in EsoState so the history can
/// snapshot and replay it.
class Eso {
 public:
  /// @throws std::invalid_argument for wrong eigenvalue counts, unstable requests, a
  ///         dynamic ESO on a model that is not the 3-state chain, or a model whose (A, C) is
  ///         not observable (a state no row of C sees, or no single row with which the
  ///         placement is numerically possible at T = 1e-5, 1e-3 or 0.1 s).
  Eso(const EmbeddedModel& model, const EsoConfig& config);

  /// Order of the observer (n for static, n + 1 for dynamic).
  int order() const { return order_; }
  const EsoConfig& config() const { return config_; }

  /// Gains for interval T_s and the sensor channel that produced the pending innovation
  /// (without EsoConfig::channels: channel r is row r of C). No heap allocation.
  /// @pre T_s > 0, 0 <= channel < channels().
  void ComputeGains(double T_s, int channel, EsoGains* g) const;

  /// Number of sensor channels and the row of C of each.
  int channels() const { return static_cast<int>(ch_.size()); }
  int channel_row(int channel) const { return ch_[static_cast<std::size_t>(channel)].row; }
  /// Rows of C the channel measures (consecutive from channel_row).
  int channel_rows(int channel) const { return ch_[static_cast<std::size_t>(channel)].rows; }
  /// Size of the block of eigenvalues the channel places (n: the whole state) and the index
  /// of its first eigenvalue in eso.eigenvalues_rad_s.
  int channel_block(int channel) const { return ch_[static_cast<std::size_t>(channel)].k; }
  int channel_first_eigenvalue(int channel) const {
    return ch_[static_cast<std::size_t>(channel)].first;
  }
  /// True when every channel sees the whole state.
  bool channels_full() const;
  /// True when several channels see the whole state: one fused design for them (rule 4 of
  /// docs/config.md), so no channel alone is the loop; the certificate checks the cycle.
  bool channels_fused() const { return fused_rows_ > 1; }
  /// Share of the fused steps of each channel (its rate over the sum of all channels' rates;
  /// 1 / channels() without rates).
  double channel_share(int channel) const { return ch_[static_cast<std::size_t>(channel)].share; }

  /// Propagates `s` over one interval: x = Phi x + du + L e + Lp p; p = (1-beta) p + e, where
  /// du is the (already integrated) command contribution over the interval.
  void Propagate(const DiscreteModel& dm, const EsoGains& g, const VecX& du, EsoState* s) const;

  /// A posteriori (filtered) estimate at the stamp of `s`, which uses the pending innovation:
  /// x+ = x + M e + Mp p with Phi [M Mp] = [L Lp] for the gains `g` of an interval T (dm and
  /// g for that T). Then Phi x+ + du is exactly what Propagate(dm, g, du) gives for x, so
  /// propagating x+ open loop over T reproduces the predictor-form step. Back substitution
  /// for an upper-triangular Phi (the integrator chains), else full-pivot LU in the model's
  /// scaled coordinates. Returns false (x untouched) if Phi is numerically singular (possible
  /// only for an Euler Phi = I + A T of a generic model). No heap allocation.
  bool Filter(const DiscreteModel& dm, const EsoGains& g, const EsoState& s, VecX* x) const;

  /// Closed-loop error matrix of one interval in the observer's own coordinates (x, p):
  /// what Propagate does to the error when the measurement is exact. For reports and tests.
  MatX ErrorMatrix(const DiscreteModel& dm, const EsoGains& g, int channel) const;

 private:
  // S(T) of the placement for sensor row `row`: the model's own (chain factories) or the
  // output scaling of that row, chosen at construction.
  VecX ScalingAt(double T_s, int row) const;
  // The gains placed for T (no cap).
  void PlaceGains(double T_s, int channel, EsoGains* g) const;
  // The gains placed for T with the eigenvalues mapped at T_map (T_map = T: the paper's).
  void PlaceGainsWith(double T_s, double T_map, int channel, EsoGains* g) const;
  // The channels of config.channels: their blocks (constructor only).
  void DesignChannels();
  struct ChannelDesign;
  // Rule 5: the design of a full multi-row channel's rows if they are strictly nested, else
  // null (constructor only).
  std::shared_ptr<const Eso> NestedRowsDesign(const ChannelDesign& d) const;

  struct ChannelDesign {
    int row = 0;
    int k = 0;            // eigenvalues placed (n: the whole state)
    int first = 0;        // index of the first in eso.eigenvalues_rad_s
    bool full = true;     // the whole state: the paper's placement with row `row`
    CVecX s;              // k continuous eigenvalues (noise-scaled)
    MatX U;               // partial: n x k orthonormal basis of the block
    TimeScaling scaling;  // partial: output scaling of the restricted pair (U' A U, c U)
    int rows = 1;         // rows of C measured, consecutive from `row` (several: rule 5, its
                          // rows stacked; `scaling` is theirs)
    // Rule 5, rows with nested parts of the state: the design of the rows as one-row channels
    // (rule 2 among them), each row's gain from it, applied together (null: stacked placement).
    std::shared_ptr<const Eso> rows_eso;
    int fused = -1;       // fused full channel: its row in fused_C_ (-1: places alone)
    double weight = 1.0;  // fused: factor on that row's column (information weight / kappa)
    double share = 1.0;   // share of the steps (rate / sum of rates)
  };
  // Rule 4 for the channels `members` (all see the whole state; constructor only).
  void DesignFused(const std::vector<std::size_t>& members, bool densities, double rate_sum,
                   const ContinuousEigenvalues& block);
  // The fused full channels' design (rule 4): the column of `d` of the stacked placement.
  bool PlaceFused(const DiscreteModel& dm, double T_s, const ChannelDesign& d, const CVecX& gamma,
                  VecX* L) const;
  // Multi-output placement of the stacked pair (N, Cs) in the coordinates x = S x_tilde
  // (falling back on S = I if asked): eig(N - L Cs) = gamma, one column of L per row of Cs.
  static bool PlaceStacked(const MatX& N, const VecX& S, const MatYX& Cs, const CVecX& gamma,
                           bool unscaled_fallback, MatXY* L);

  EmbeddedModel model_;
  EsoConfig config_;
  CVecX s_;
  int order_ = 0;
  bool own_scaling_ = false;  // the model carries no S(T): row_scaling_ is used
  TimeScaling row_scaling_[kMaxOutputs];
  std::vector<ChannelDesign> ch_;
  // Fused full channels (rule 4): one representative row per direction (parallel rows are one
  // direction), best noise first, and their output scaling.
  MatYX fused_C_;
  int fused_rows_ = 0;  // channels in the fused design (0 or 1: none)
  TimeScaling fused_scaling_;
};

}  // namespace aemc::control
