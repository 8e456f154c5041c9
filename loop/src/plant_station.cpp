// PlantStation: the command buffer's changes applied to the model at their own instants.
#include "aemc/loop/plant_station.h"

#include <algorithm>

namespace aemc::loop {

PlantStation::PlantStation(const StationConfig& config, PlantModel* model)
    : config_(config), model_(model), buffer_(config.buffer), last_input_(buffer_.current()) {}

void PlantStation::Apply(std::int64_t t_us) {
  if (model_ != nullptr) model_->AdvanceTo(t_us);
  const std::vector<double>& u = buffer_.at(PlantClock(t_us));
  if (model_ != nullptr && (!input_set_ || u != last_input_)) {
    model_->SetInput(u);
    std::copy(u.begin(), u.end(), last_input_.begin());  // same size nu: no allocation
  }
  input_set_ = true;
  now_us_ = std::max(now_us_, t_us);
}

void PlantStation::Advance(std::int64_t t_us) {
  if (now_us_ != INT64_MIN) t_us = std::max(t_us, now_us_);
  // Each change at its own instant: the model integrates up to it under the old value. The
  // buffer moves its next change past every time it was advanced to, so this ends; the guard
  // only protects against a buffer that would not.
  for (std::int64_t next = NextEventUs(); next <= t_us;) {
    Apply(now_us_ == INT64_MIN ? next : std::max(next, now_us_));
    const std::int64_t after = NextEventUs();
    if (after <= next) break;
    next = after;
  }
  Apply(t_us);
}

std::int64_t PlantStation::NextEventUs() const {
  const std::int64_t change = buffer_.next_change_us();
  return change == INT64_MAX ? INT64_MAX : HostTime(change);
}

plant::SubmitResult PlantStation::OnCommand(const Command& c, std::int64_t t_us) {
  Advance(t_us);
  plant::CommandView v;
  v.seq = c.seq;
  v.apply_at_us = c.apply_at_us;
  v.u = c.u.data();
  v.nu = static_cast<std::size_t>(c.u.size());
  v.valid_us = c.valid_us;
  v.horizon_dt_us = c.horizon_dt_us;
  if (c.horizon.cols() > 0) {
    // Columns are contiguous (column-major); a row count other than nu makes it invalid.
    v.horizon = c.horizon.data();
    v.horizon_len = static_cast<std::size_t>(c.horizon.cols());
    if (c.horizon.rows() != c.u.size()) v.horizon = nullptr;
  }
  const plant::SubmitResult r = buffer_.submit(v, PlantClock(now_us_));
  Apply(now_us_);
  return r;
}

Measurement PlantStation::Sample(std::int64_t t_us, const control::VecY& y, int channel) {
  Advance(t_us);
  Measurement m;
  m.seq = next_seq_++;
  m.t_us = PlantClock(now_us_);
  m.channel = channel;
  m.y = y;
  const plant::AppliedCommand& a = buffer_.applied();
  if (a.has_command && !a.fallback) {
    m.has_applied = true;
    m.applied = Applied{a.seq, a.t_us};
  }
  return m;
}

Measurement PlantStation::SampleTicks(std::int64_t t_us, std::uint64_t ticks,
                                      const control::VecY& y, int channel) {
  Measurement m = Sample(t_us, y, channel);
  m.has_ticks = true;
  m.ticks = ticks;
  return m;
}

}  // namespace aemc::loop
