// Link: seeded delay, jitter, loss, reordering and duplication for one direction.
#include "aemc/plant/link.h"

#include <algorithm>
#include <cmath>
#include <ostream>

#include "validate.h"

namespace aemc::plant {

namespace {
constexpr double kMaxDelay_s = 1e6;
constexpr std::uint64_t kLossStream = 11;
constexpr std::uint64_t kJitterStream = 12;
constexpr std::uint64_t kReorderStream = 13;
constexpr std::uint64_t kDuplicateStream = 14;
constexpr std::uint64_t kDuplicateJitterStream = 15;
// Redraw budget of the truncated normal: with mean >= 0 each draw is accepted with
// probability >= 1/2, so running out has probability <= 2^-64.
constexpr int kMaxNormalRedraws = 64;
}  // namespace

const char* to_string(JitterKind kind) {
  switch (kind) {
    case JitterKind::kNone:
      return "none";
    case JitterKind::kUniform:
      return "uniform";
    case JitterKind::kNormal:
      return "normal";
    case JitterKind::kPareto:
      return "pareto";
  }
  return "none";
}

std::optional<JitterKind> parse_jitter_kind(std::string_view text) {
  if (text == "none") return JitterKind::kNone;
  if (text == "uniform") return JitterKind::kUniform;
  if (text == "normal") return JitterKind::kNormal;
  if (text == "pareto") return JitterKind::kPareto;
  return std::nullopt;
}

const char* to_string(LossKind kind) {
  switch (kind) {
    case LossKind::kNone:
      return "none";
    case LossKind::kBernoulli:
      return "bernoulli";
    case LossKind::kGilbertElliott:
      return "gilbert_elliott";
  }
  return "none";
}

std::optional<LossKind> parse_loss_kind(std::string_view text) {
  if (text == "none") return LossKind::kNone;
  if (text == "bernoulli") return LossKind::kBernoulli;
  if (text == "gilbert_elliott") return LossKind::kGilbertElliott;
  return std::nullopt;
}

const char* to_string(DropReason reason) {
  switch (reason) {
    case DropReason::kNone:
      return "none";
    case DropReason::kBernoulli:
      return "loss_bernoulli";
    case DropReason::kGoodState:
      return "loss_ge_good";
    case DropReason::kBadState:
      return "loss_ge_bad";
  }
  return "none";
}

double LossConfig::mean_loss_rate() const {
  switch (kind) {
    case LossKind::kNone:
      return 0.0;
    case LossKind::kBernoulli:
      return p;
    case LossKind::kGilbertElliott: {
      const double sum = p_good_to_bad + p_bad_to_good;
      if (sum == 0.0) return loss_in_good;  // the chain never leaves Good
      return (p_bad_to_good * loss_in_good + p_good_to_bad * loss_in_bad) / sum;
    }
  }
  return 0.0;
}

double LossConfig::mean_bad_run() const { return 1.0 / p_bad_to_good; }

void LinkConfig::validate(const std::string& field) const {
  detail::require_range(field + ".delay_s", delay_s, 0.0, kMaxDelay_s);
  const std::string jf = field + ".jitter";
  switch (jitter.kind) {
    case JitterKind::kNone:
      break;
    case JitterKind::kUniform:
      detail::require_range(jf + ".max_s", jitter.max_s, 0.0, kMaxDelay_s);
      break;
    case JitterKind::kNormal:
      detail::require_range(jf + ".mean_s", jitter.mean_s, 0.0, kMaxDelay_s);
      detail::require_range(jf + ".sigma_s", jitter.sigma_s, 0.0, kMaxDelay_s);
      break;
    case JitterKind::kPareto:
      detail::require_range(jf + ".scale_s", jitter.scale_s, 0.0, kMaxDelay_s);
      if (!(jitter.scale_s > 0.0)) {
        detail::fail(jf + ".scale_s", detail::format_number(jitter.scale_s),
                     "is outside the allowed range (0, 1e6]");
      }
      detail::require_positive(jf + ".shape", jitter.shape);
      break;
  }
  const std::string lf = field + ".loss";
  switch (loss.kind) {
    case LossKind::kNone:
      break;
    case LossKind::kBernoulli:
      detail::require_probability(lf + ".p", loss.p);
      break;
    case LossKind::kGilbertElliott:
      detail::require_probability(lf + ".p_good_to_bad", loss.p_good_to_bad);
      detail::require_probability(lf + ".p_bad_to_good", loss.p_bad_to_good);
      detail::require_probability(lf + ".loss_in_good", loss.loss_in_good);
      detail::require_probability(lf + ".loss_in_bad", loss.loss_in_bad);
      break;
  }
  detail::require_probability(field + ".reorder_probability", reorder_probability);
  detail::require_range(field + ".reorder_extra_s", reorder_extra_s, 0.0, kMaxDelay_s);
  detail::require_probability(field + ".duplicate_probability", duplicate_probability);
}

namespace {
const LinkConfig& validated(const LinkConfig& c) {
  c.validate();
  return c;
}
}  // namespace

Link::Link(const LinkConfig& config)
    : config_(validated(config)),
      loss_rng_(derive_seed(config_.seed, kLossStream)),
      jitter_rng_(derive_seed(config_.seed, kJitterStream)),
      reorder_rng_(derive_seed(config_.seed, kReorderStream)),
      duplicate_rng_(derive_seed(config_.seed, kDuplicateStream)),
      duplicate_jitter_rng_(derive_seed(config_.seed, kDuplicateJitterStream)) {}

double Link::draw_jitter(Rng& rng) {
  const JitterConfig& j = config_.jitter;
  switch (j.kind) {
    case JitterKind::kNone:
      return 0.0;
    case JitterKind::kUniform:
      return j.max_s * rng.uniform01();
    case JitterKind::kNormal: {
      double x = 0.0;
      for (int i = 0; i < kMaxNormalRedraws; ++i) {
        x = rng.normal(j.mean_s, j.sigma_s);
        if (x >= 0.0) return x;
      }
      return 0.0;
    }
    case JitterKind::kPareto:
      return rng.pareto(j.scale_s, j.shape);
  }
  return 0.0;
}

std::int64_t Link::delivery_time(std::int64_t t_send_us, double extra_s) const {
  const double total_s = std::min(config_.delay_s + extra_s, kMaxDelay_s);
  return detail::saturating_add(t_send_us, std::llround(total_s * 1e6));
}

Deliveries Link::submit(std::int64_t t_send_us, std::uint64_t packet_id) {
  LinkTraceEntry e;
  e.packet_id = packet_id;
  e.t_send_us = t_send_us;

  // Loss: fixed draws per packet (1 Bernoulli, 2 Gilbert-Elliott).
  const LossConfig& loss = config_.loss;
  switch (loss.kind) {
    case LossKind::kNone:
      break;
    case LossKind::kBernoulli:
      if (loss_rng_.bernoulli(loss.p)) {
        e.dropped = true;
        e.reason = DropReason::kBernoulli;
      }
      break;
    case LossKind::kGilbertElliott: {
      const double p_leave = ge_bad_ ? loss.p_bad_to_good : loss.p_good_to_bad;
      if (loss_rng_.bernoulli(p_leave)) ge_bad_ = !ge_bad_;
      e.ge_bad = ge_bad_;
      if (loss_rng_.bernoulli(ge_bad_ ? loss.loss_in_bad : loss.loss_in_good)) {
        e.dropped = true;
        e.reason = ge_bad_ ? DropReason::kBadState : DropReason::kGoodState;
      }
      break;
    }
  }

  // The other streams draw for every packet, lost or not (common random numbers).
  e.jitter_s[0] = draw_jitter(jitter_rng_);
  const bool reorder = reorder_rng_.bernoulli(config_.reorder_probability);
  const bool duplicate = duplicate_rng_.bernoulli(config_.duplicate_probability);
  e.jitter_s[1] = draw_jitter(duplicate_jitter_rng_);

  ++counters_.submitted;
  if (e.dropped) {
    ++counters_.dropped;
  } else {
    e.reordered = reorder;
    e.duplicated = duplicate;
    e.deliveries.t_us[0] =
        delivery_time(t_send_us, e.jitter_s[0] + (reorder ? config_.reorder_extra_s : 0.0));
    e.deliveries.count = 1;
    if (duplicate) {
      e.deliveries.t_us[1] = delivery_time(t_send_us, e.jitter_s[1]);
      e.deliveries.count = 2;
      ++counters_.duplicated;
    }
    if (reorder) ++counters_.reordered;
    counters_.delivered += e.deliveries.count;
  }
  if (config_.trace) trace_.push_back(e);
  return e.deliveries;
}

void Link::write_trace_csv_header(std::ostream& os) {
  os << "packet_id,t_send_us,dropped,reason,ge_state,reordered,duplicated,n_deliveries,"
        "t_deliver0_us,t_deliver1_us,jitter0_s,jitter1_s\n";
}

void Link::write_trace_csv_row(std::ostream& os, const LinkTraceEntry& e) const {
  const bool ge = config_.loss.kind == LossKind::kGilbertElliott;
  os << e.packet_id << ',' << e.t_send_us << ',' << (e.dropped ? 1 : 0) << ','
     << to_string(e.reason) << ',' << (ge ? (e.ge_bad ? "bad" : "good") : "") << ','
     << (e.reordered ? 1 : 0) << ',' << (e.duplicated ? 1 : 0) << ','
     << static_cast<int>(e.deliveries.count) << ',';
  if (e.deliveries.count > 0) os << e.deliveries.t_us[0];
  os << ',';
  if (e.deliveries.count > 1) os << e.deliveries.t_us[1];
  os << ',' << detail::format_number(e.jitter_s[0]) << ',' << detail::format_number(e.jitter_s[1])
     << '\n';
}

void Link::write_trace_csv(std::ostream& os) const {
  write_trace_csv_header(os);
  for (const LinkTraceEntry& e : trace_) write_trace_csv_row(os, e);
}

void SetBernoulliLoss(LinkConfig* link, double p) {
  link->loss = LossConfig{};
  link->loss.kind = p > 0 ? LossKind::kBernoulli : LossKind::kNone;
  link->loss.p = p;
}

void SetBurstLoss(LinkConfig* link, double p, double mean_burst_packets) {
  link->loss = LossConfig{};
  if (p <= 0) return;
  link->loss.kind = LossKind::kGilbertElliott;
  link->loss.p_bad_to_good = 1.0 / mean_burst_packets;
  link->loss.p_good_to_bad = std::min(1.0, p * link->loss.p_bad_to_good / (1.0 - p));
  link->loss.loss_in_good = 0.0;
  link->loss.loss_in_bad = 1.0;
}

void SetUniformJitter(LinkConfig* link, double max_s) {
  link->jitter = JitterConfig{};
  if (max_s > 0) {
    link->jitter.kind = JitterKind::kUniform;
    link->jitter.max_s = max_s;
  }
}

}  // namespace aemc::plant
