// Summary of one aemc-plant run: statistics helpers, JSON and text forms.
#include "aemc/plant_app/summary.h"

#include <algorithm>
#include <cmath>
#include <iomanip>
#include <limits>
#include <sstream>

namespace aemc::plant_app {

namespace {

using nlohmann::json;

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

json Num(double v) { return std::isfinite(v) ? json(v) : json(); }

std::string Fmt(double v, int prec = 4) {
  if (!std::isfinite(v)) return "-";
  std::ostringstream os;
  os << std::setprecision(prec) << v;
  return os.str();
}

std::string Counts(const std::map<std::string, std::uint64_t>& m) {
  std::string s;
  for (const auto& [k, v] : m) {
    if (v == 0) continue;
    s += (s.empty() ? "" : ", ") + k + " " + std::to_string(v);
  }
  return s.empty() ? "none" : s;
}

}  // namespace

IntervalStats IntervalStats::From(std::vector<std::int64_t> v) {
  IntervalStats s;
  s.n = v.size();
  if (v.empty()) {
    s.mean_s = s.std_s = s.min_s = s.max_s = s.p99_s = kNaN;
    return s;
  }
  // Sums in integers (exact for any realistic run), the spread about the exact mean.
  long double sum = 0;
  for (std::int64_t x : v) sum += static_cast<long double>(x);
  const long double mean = sum / static_cast<long double>(v.size());
  long double m2 = 0;
  for (std::int64_t x : v)
    m2 += (static_cast<long double>(x) - mean) * (static_cast<long double>(x) - mean);
  s.mean_s = static_cast<double>(mean * 1e-6L);
  s.std_s = static_cast<double>(std::sqrt(m2 / static_cast<long double>(v.size())) * 1e-6L);
  std::sort(v.begin(), v.end());
  s.min_s = static_cast<double>(v.front()) * 1e-6;
  s.max_s = static_cast<double>(v.back()) * 1e-6;
  // Nearest-rank percentile: the smallest value with at least 99 % of the values <= it.
  const auto rank = static_cast<std::size_t>(std::ceil(0.99 * static_cast<double>(v.size())));
  s.p99_s = static_cast<double>(v[std::min(v.size() - 1, rank == 0 ? 0 : rank - 1)]) * 1e-6;
  return s;
}

json IntervalStats::ToJson() const {
  return json{{"n", n},
              {"mean_s", Num(mean_s)},
              {"std_s", Num(std_s)},
              {"min_s", Num(min_s)},
              {"max_s", Num(max_s)},
              {"p99_s", Num(p99_s)}};
}

json LinkSummary::ToJson() const {
  return json{
      {"submitted", submitted},          {"delivered", delivered}, {"duplicated", duplicated},
      {"reordered", reordered},          {"dropped", dropped},     {"dropped_total", dropped_total},
      {"pending_at_end", pending_at_end}, {"offline_buffered", offline_buffered},
      {"offline_sent", offline_sent},     {"offline_at_end", offline_at_end}};
}

json ChannelSummary::ToJson() const {
  return json{{"samples", samples},
              {"published", published},
              {"published_duplicates", published_duplicates},
              {"uplink", uplink.ToJson()}};
}

json Summary::ToJson() const {
  json tracking_j =
      json{{"has_target", tracking.has_target},
           {"target", tracking.has_target ? json(tracking.target) : json()},
           {"mode", tracking.mode},
           {"last_change_s", tracking.has_target ? json(tracking.last_change_s) : json()},
           {"settle_after_s", tracking.settle_after_s},
           {"samples", tracking.samples},
           {"rms", tracking.samples ? Num(tracking.rms) : json()},
           {"max", tracking.samples ? Num(tracking.max) : json()}};
  json channels_j = json::array();
  for (const ChannelSummary& c : channels) channels_j.push_back(c.ToJson());
  json j{
      {"version", version},
      {"plant_id", plant_id},
      {"plant_kind", to_string(kind)},
      {"pace", pace},
      {"seed", seed},
      {"stopped_by", stopped_by},
      {"duration_s", duration_s},
      {"wall_s", wall_s},
      {"plant_clock_offset_us", plant_clock_offset_us},
      {"samples", samples},
      {"published", published},
      {"published_duplicates", published_duplicates},
      {"uplink", uplink.ToJson()},
      {"downlink", downlink.ToJson()},
      {"commands",
       {{"received", commands.received},
        {"decoded", commands.decoded},
        {"rejected", commands.rejected},
        {"rejected_total", commands.rejected_total},
        {"accepted", commands.accepted},
        {"stale", commands.stale},
        {"invalid", commands.invalid},
        {"expired", commands.expired},
        {"superseded", commands.superseded},
        {"overflow", commands.overflow},
        {"late_applied", commands.late_applied},
        {"horizon_steps_used", commands.horizon_steps_used},
        {"took_effect", commands.took_effect}}},
      {"fallback",
       {{"count", fallback.count},
        {"total_s", fallback.total_s},
        {"waiting_s", fallback.waiting_s},
        {"at_end", fallback.at_end}}},
      {"applied_after_validity", applied_after_validity},
      {"pacing",
       {{"events", pacing.events},
        {"overruns", pacing.overruns},
        {"tolerance_ms", pacing.tolerance_ms},
        {"max_lateness_ms", pacing.max_lateness_ms},
        {"p99_lateness_ms", pacing.p99_lateness_ms}}},
      {"tracking", tracking_j},
      {"targets",
       {{"received", targets.received},
        {"rejected", targets.rejected},
        {"changes", targets.changes}}},
      {"T_i", {{"sampled", ti_sampled.ToJson()}, {"published", ti_published.ToJson()}}},
      {"inbox_overflow", inbox_overflow},
      {"transport",
       {{"connects", connects},
        {"connection_losses", connection_losses},
        {"connect_error", connect_error}}},
  };
  if (!channels.empty()) j["channels"] = channels_j;
  if (!u_max_abs.empty()) j["matrices"] = {{"final_state", final_state}, {"u_max_abs", u_max_abs}};
  return j;
}

void Summary::WriteText(std::ostream& os) const {
  os << "aemc-plant " << version << ": plant " << plant_id << " (" << to_string(kind) << "), "
     << Fmt(duration_s, 6) << " s plant time in " << Fmt(wall_s, 6) << " s wall (pace " << pace
     << "), ended by " << stopped_by << "\n";
  os << "  samples " << samples << ", published " << published << " (" << published_duplicates
     << " duplicates), uplink dropped " << uplink.dropped_total << " (" << Counts(uplink.dropped)
     << "), pending at end " << uplink.pending_at_end;
  if (uplink.offline_buffered > 0) {
    os << ", kept while disconnected " << uplink.offline_buffered << " (sent later "
       << uplink.offline_sent << ", still kept at end " << uplink.offline_at_end << ")";
  }
  os << "\n";
  for (std::size_t i = 0; i < channels.size(); ++i) {
    const ChannelSummary& c = channels[i];
    os << "    ch " << i << ": samples " << c.samples << ", published " << c.published << " ("
       << c.published_duplicates << " duplicates), uplink dropped " << c.uplink.dropped_total
       << " (" << Counts(c.uplink.dropped) << "), pending at end " << c.uplink.pending_at_end
       << ", kept at end " << c.uplink.offline_at_end << "\n";
  }
  os << "  commands received " << commands.received << ", rejected " << commands.rejected_total
     << " (" << Counts(commands.rejected) << "), downlink dropped " << downlink.dropped_total
     << " (" << Counts(downlink.dropped) << ")\n";
  os << "  buffer: accepted " << commands.accepted << ", took effect " << commands.took_effect
     << ", stale " << commands.stale << ", expired " << commands.expired << ", superseded "
     << commands.superseded << ", late " << commands.late_applied << ", invalid "
     << commands.invalid << ", overflow " << commands.overflow << ", horizon steps "
     << commands.horizon_steps_used << "\n";
  os << "  fallback: " << fallback.count << " times, " << Fmt(fallback.total_s) << " s (plus "
     << Fmt(fallback.waiting_s) << " s before the first command)"
     << (fallback.at_end ? ", on the safe command at the end" : "") << "\n";
  os << "  applied after validity: " << applied_after_validity << "\n";
  os << "  pacing: " << pacing.events << " events, " << pacing.overruns << " overruns (> "
     << Fmt(pacing.tolerance_ms) << " ms late), lateness p99 " << Fmt(pacing.p99_lateness_ms)
     << " ms, max " << Fmt(pacing.max_lateness_ms) << " ms\n";
  if (tracking.has_target) {
    os << "  tracking (" << tracking.mode << " target " << Fmt(tracking.target) << ", from "
       << Fmt(tracking.settle_after_s) << " s after the change at " << Fmt(tracking.last_change_s)
       << " s): ";
    if (tracking.samples) {
      os << "rms " << Fmt(tracking.rms) << ", max " << Fmt(tracking.max) << " over "
         << tracking.samples << " samples\n";
    } else {
      os << "no samples in the window yet\n";
    }
  } else {
    os << "  tracking: no target received\n";
  }
  os << "  T_i sampled: mean " << Fmt(ti_sampled.mean_s * 1e3) << " ms, std "
     << Fmt(ti_sampled.std_s * 1e3) << " ms, max " << Fmt(ti_sampled.max_s * 1e3)
     << " ms; published: mean " << Fmt(ti_published.mean_s * 1e3) << " ms, p99 "
     << Fmt(ti_published.p99_s * 1e3) << " ms, max " << Fmt(ti_published.max_s * 1e3) << " ms\n";
  os << "  broker: " << connects << " connects, " << connection_losses << " losses";
  if (inbox_overflow) os << ", inbox overflow " << inbox_overflow;
  os << "\n";
}

}  // namespace aemc::plant_app
