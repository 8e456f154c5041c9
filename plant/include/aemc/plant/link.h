// One direction of a network link: constant delay, jitter, Bernoulli or Gilbert-Elliott loss,
// reordering and duplication, seeded and traced.
#pragma once

#include <array>
#include <cstdint>
#include <iosfwd>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "aemc/plant/rng.h"

namespace aemc::plant {

enum class JitterKind { kNone, kUniform, kNormal, kPareto };

/// "none", "uniform", "normal", "pareto".
const char* to_string(JitterKind kind);
std::optional<JitterKind> parse_jitter_kind(std::string_view text);

/// Extra delay (s) added to the constant delay of each packet, always >= 0.
struct JitterConfig {
  JitterKind kind = JitterKind::kNone;
  /// uniform: U[0, max_s]; mean max_s / 2, variance max_s^2 / 12.
  double max_s = 0.0;
  /// normal: N(mean_s, sigma_s^2) truncated at 0, i.e. conditioned on >= 0 (negative draws are
  /// redrawn, not clamped). With mean_s = 0 this is the half-normal: mean sigma sqrt(2/pi),
  /// variance sigma^2 (1 - 2/pi). mean_s >= 0 keeps the acceptance rate >= 1/2.
  double mean_s = 0.0;
  double sigma_s = 0.0;
  /// pareto: type I, support [scale_s, inf), P(X > x) = (scale_s / x)^shape; mean
  /// shape scale_s / (shape - 1) for shape > 1, infinite otherwise.
  double scale_s = 0.0;
  double shape = 0.0;
};

enum class LossKind { kNone, kBernoulli, kGilbertElliott };

/// "none", "bernoulli", "gilbert_elliott".
const char* to_string(LossKind kind);
std::optional<LossKind> parse_loss_kind(std::string_view text);

/// Packet loss.
///
/// bernoulli: each packet independently lost with probability p.
///
/// gilbert_elliott: a two-state Markov chain, Good (G) and Bad (B), stepped once per packet
/// (state starts Good; for each packet the chain first moves, G->B with p_good_to_bad and B->G
/// with p_bad_to_good, then the packet is lost with loss_in_good or loss_in_bad of the new
/// state). Stationary P(B) = p_good_to_bad / (p_good_to_bad + p_bad_to_good), so the mean loss
/// rate is (p_bad_to_good loss_in_good + p_good_to_bad loss_in_bad) / (p_good_to_bad +
/// p_bad_to_good). The chain stays in B for a geometric number of packets with mean
/// 1 / p_bad_to_good; with loss_in_good = 0 and loss_in_bad = 1 (the simple Gilbert model) that
/// is the mean loss-burst length.
struct LossConfig {
  LossKind kind = LossKind::kNone;
  double p = 0.0;
  double p_good_to_bad = 0.0;
  double p_bad_to_good = 1.0;
  double loss_in_good = 0.0;
  double loss_in_bad = 1.0;

  /// The long-run fraction of packets lost, from the formulas above.
  double mean_loss_rate() const;
  /// Mean number of consecutive packets in the Bad state, 1 / p_bad_to_good.
  double mean_bad_run() const;
};

struct LinkConfig {
  /// Constant one-way delay (s), e.g. the paper's 0.83.
  double delay_s = 0.0;
  JitterConfig jitter;
  LossConfig loss;
  /// Each delivered packet is held back by a further reorder_extra_s with this probability,
  /// so later packets overtake it.
  double reorder_probability = 0.0;
  double reorder_extra_s = 0.0;
  /// Each delivered packet is delivered twice with this probability; the copy gets the
  /// constant delay plus its own independent jitter draw (no reorder delay).
  double duplicate_probability = 0.0;
  std::uint64_t seed = 1;
  /// Keep a trace entry per submitted packet (memory grows with the packet count; see
  /// Link::clear_trace to stream it out).
  bool trace = true;

  /// @throws std::invalid_argument naming `field`.<member> (e.g. "link.loss.p"), the value and
  /// the allowed range: delays and jitter parameters >= 0 and at most 1e6 s, probabilities in
  /// [0, 1], pareto scale and shape > 0, normal mean >= 0.
  void validate(const std::string& field = "link") const;
};

/// Command-line impairment overrides shared by aemc-sim and aemc-plant (replace the link's
/// loss or jitter model).
/// Bernoulli loss p on every packet (p = 0: no loss).
void SetBernoulliLoss(LinkConfig* link, double p);
/// Gilbert-Elliott with loss only in the bad state, mean loss rate p and mean burst length L
/// packets: p_bad_to_good = 1/L, p_good_to_bad = p p_bad_to_good / (1 - p) (p = 0: no loss).
void SetBurstLoss(LinkConfig* link, double p, double mean_burst_packets);
/// Uniform jitter on [0, max_s] (0: none).
void SetUniformJitter(LinkConfig* link, double max_s);

/// Delivery times of one submitted packet: none (lost), one, or two (duplicated; [0] is the
/// original, [1] the copy, not necessarily in time order).
struct Deliveries {
  std::array<std::int64_t, 2> t_us{};
  std::uint8_t count = 0;

  std::size_t size() const { return count; }
  bool empty() const { return count == 0; }
  std::int64_t operator[](std::size_t i) const { return t_us[i]; }
  const std::int64_t* begin() const { return t_us.data(); }
  const std::int64_t* end() const { return t_us.data() + count; }
};

enum class DropReason : std::uint8_t {
  kNone,       ///< delivered
  kBernoulli,  ///< lost by the Bernoulli model
  kGoodState,  ///< lost by Gilbert-Elliott in the Good state
  kBadState,   ///< lost by Gilbert-Elliott in the Bad state
};

/// "none", "loss_bernoulli", "loss_ge_good", "loss_ge_bad".
const char* to_string(DropReason reason);

/// Every decision the link took for one packet.
struct LinkTraceEntry {
  std::uint64_t packet_id = 0;
  std::int64_t t_send_us = 0;
  bool dropped = false;
  DropReason reason = DropReason::kNone;
  bool ge_bad = false;  ///< Gilbert-Elliott state for this packet (false for other models)
  bool reordered = false;
  bool duplicated = false;
  std::array<double, 2> jitter_s{};  ///< jitter drawn for the original and the copy
  Deliveries deliveries;
};

struct LinkCounters {
  std::uint64_t submitted = 0;
  std::uint64_t dropped = 0;
  std::uint64_t delivered = 0;  ///< deliveries, copies included
  std::uint64_t reordered = 0;
  std::uint64_t duplicated = 0;
};

/// One direction of an impaired network link.
///
/// Each source of randomness has its own generator seeded from `seed` (loss, jitter,
/// reordering, duplication, the copy's jitter), and each consumes a fixed number of draws per
/// packet whether or not the packet is lost (the truncated normal excepted, which redraws
/// negative values). So the same seed gives bit-identical decisions, and changing, say, the
/// loss rate leaves the jitter of every packet unchanged. Delivery time = t_send_us +
/// round((delay_s + jitter + reorder extra) * 1e6), the extra delay capped at 1e6 s.
class Link {
 public:
  /// @throws std::invalid_argument if config.validate() does.
  explicit Link(const LinkConfig& config);

  /// Decides the fate of one packet. Never throws; allocates only to grow the trace.
  Deliveries submit(std::int64_t t_send_us, std::uint64_t packet_id);

  const LinkCounters& counters() const { return counters_; }
  const LinkConfig& config() const { return config_; }
  const std::vector<LinkTraceEntry>& trace() const { return trace_; }
  void clear_trace() { trace_.clear(); }

  /// CSV with one header line and one row per trace entry:
  /// packet_id,t_send_us,dropped,reason,ge_state,reordered,duplicated,n_deliveries,
  /// t_deliver0_us,t_deliver1_us,jitter0_s,jitter1_s (absent deliveries are empty fields,
  /// ge_state is "good"/"bad" for Gilbert-Elliott and empty otherwise).
  void write_trace_csv(std::ostream& os) const;
  static void write_trace_csv_header(std::ostream& os);
  void write_trace_csv_row(std::ostream& os, const LinkTraceEntry& e) const;

 private:
  double draw_jitter(Rng& rng);
  std::int64_t delivery_time(std::int64_t t_send_us, double extra_s) const;

  LinkConfig config_;
  Rng loss_rng_;
  Rng jitter_rng_;
  Rng reorder_rng_;
  Rng duplicate_rng_;
  Rng duplicate_jitter_rng_;
  bool ge_bad_ = false;
  LinkCounters counters_;
  std::vector<LinkTraceEntry> trace_;
};

}  // namespace aemc::plant
