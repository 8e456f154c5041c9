/* aemc_mcu: the plant-side command buffer, echo and seq in C99 (see aemc_mcu.h). A line by line
 * port of plant/src/command_buffer.cpp (CommandBuffer) and the echo and seq of
 * loop/src/plant_station.cpp, on fixed arrays. */
#include "aemc_mcu.h"

/* ---- helpers ---- */

/* Plain loops instead of <string.h>: the core needs only the freestanding headers <stddef.h> and
 * <stdint.h> (a compiler may still turn a loop into a memcpy call; every C toolchain has one). */
static void copy_reals(aemc_mcu_real* to, const aemc_mcu_real* from, size_t n) {
  size_t i;
  for (i = 0; i < n; ++i) to[i] = from[i];
}

/* Finite without <math.h>: x - x is 0 for a finite x and NaN for an infinity or a NaN (needs
 * IEEE arithmetic, i.e. no -ffast-math / -ffinite-math-only). */
static int is_finite(aemc_mcu_real x) {
  const aemc_mcu_real d = x - x;
  return d == d;
}

static int all_finite(const aemc_mcu_real* v, size_t n) {
  size_t i;
  for (i = 0; i < n; ++i) {
    if (!is_finite(v[i])) return 0;
  }
  return 1;
}

/* a + b saturated to the int64 range. */
static int64_t sat_add(int64_t a, int64_t b) {
  if (b > 0 && a > INT64_MAX - b) return INT64_MAX;
  if (b < 0 && a < INT64_MIN - b) return INT64_MIN;
  return a + b;
}

/* a * b saturated to the int64 range. */
static int64_t sat_mul(int64_t a, int64_t b) {
  if (a == 0 || b == 0) return 0;
  if (a > 0) {
    if (b > 0) return a > INT64_MAX / b ? INT64_MAX : a * b;
    return b < INT64_MIN / a ? INT64_MIN : a * b;
  }
  if (b > 0) return a < INT64_MIN / b ? INT64_MIN : a * b;
  return b < INT64_MAX / a ? INT64_MAX : a * b; /* both negative */
}

static size_t slot_count(const aemc_mcu_core* c) { return c->config.max_pending + 1; }

/* ---- names ---- */

const char* aemc_mcu_status_name(aemc_mcu_status s) {
  switch (s) {
    case AEMC_MCU_ACCEPTED:
      return "accepted";
    case AEMC_MCU_STALE:
      return "stale";
    case AEMC_MCU_EXPIRED:
      return "expired";
    case AEMC_MCU_ERR_NU:
      return "nu";
    case AEMC_MCU_ERR_NON_FINITE:
      return "non_finite";
    case AEMC_MCU_ERR_HORIZON_TOO_LONG:
      return "horizon_too_long";
    case AEMC_MCU_ERR_APPLY_AT:
      return "apply_at_us";
    case AEMC_MCU_ERR_VALID:
      return "valid_us";
    case AEMC_MCU_ERR_HORIZON_DT:
      return "horizon_dt_us";
    case AEMC_MCU_ERR_NULL:
      return "null";
    case AEMC_MCU_ERR_CONFIG_NU:
      return "config.nu";
    case AEMC_MCU_ERR_CONFIG_HORIZON:
      return "config.max_horizon";
    case AEMC_MCU_ERR_CONFIG_PENDING:
      return "config.max_pending";
    case AEMC_MCU_ERR_CONFIG_SAFE_U:
      return "config.safe_u";
    case AEMC_MCU_ERR_CONFIG_RULE:
      return "config.end_of_horizon";
    case AEMC_MCU_ERR_CONFIG_RAMP:
      return "config.ramp_us";
  }
  return "unknown";
}

int aemc_mcu_status_is_invalid(aemc_mcu_status s) {
  return s >= AEMC_MCU_ERR_NU && s <= AEMC_MCU_ERR_HORIZON_DT;
}

/* ---- configuration ---- */

void aemc_mcu_config_defaults(aemc_mcu_config* config, size_t nu) {
  size_t i;
  if (config == NULL) return;
  for (i = 0; i < AEMC_MCU_MAX_NU; ++i) config->safe_u[i] = 0;
  config->nu = nu;
  config->max_horizon = AEMC_MCU_MAX_HORIZON;
  config->max_pending = AEMC_MCU_MAX_PENDING;
  config->end_of_horizon = AEMC_MCU_RAMP;
  config->ramp_us = 200000;
}

static aemc_mcu_status check_config(const aemc_mcu_config* c) {
  if (c->nu < 1 || c->nu > AEMC_MCU_MAX_NU) return AEMC_MCU_ERR_CONFIG_NU;
  if (c->max_horizon > AEMC_MCU_MAX_HORIZON) return AEMC_MCU_ERR_CONFIG_HORIZON;
  if (c->max_pending < 1 || c->max_pending > AEMC_MCU_MAX_PENDING) {
    return AEMC_MCU_ERR_CONFIG_PENDING;
  }
  if (!all_finite(c->safe_u, c->nu)) return AEMC_MCU_ERR_CONFIG_SAFE_U;
  if (c->end_of_horizon != AEMC_MCU_HOLD && c->end_of_horizon != AEMC_MCU_RAMP &&
      c->end_of_horizon != AEMC_MCU_SAFE) {
    return AEMC_MCU_ERR_CONFIG_RULE;
  }
  if (c->ramp_us < 0 || c->ramp_us > (int64_t)3600 * 1000000) return AEMC_MCU_ERR_CONFIG_RAMP;
  return AEMC_MCU_ACCEPTED;
}

aemc_mcu_status aemc_mcu_init(aemc_mcu_core* core, const aemc_mcu_config* config) {
  aemc_mcu_status st;
  static const aemc_mcu_applied zero_applied = {0, 0, 0, 0, 0, 0, 0};
  static const aemc_mcu_counters zero_counters = {0, 0, 0, 0, 0, 0, 0, 0, 0, 0};
  aemc_mcu_config copy; /* config may point into core */
  size_t i;
  if (core == NULL || config == NULL) return AEMC_MCU_ERR_NULL;
  st = check_config(config);
  if (st != AEMC_MCU_ACCEPTED) return st;
  copy = *config;
  core->config = copy;
  for (i = 0; i < AEMC_MCU_MAX_PENDING + 1; ++i) {
    core->slots[i].seq = 0;
    core->slots[i].pending = 0; /* the values are written before they are read */
  }
  core->active = AEMC_MCU_NONE;
  for (i = 0; i < AEMC_MCU_MAX_NU; ++i) core->current[i] = copy.safe_u[i];
  core->applied = zero_applied;
  core->applied.fallback = 1;
  core->counters = zero_counters;
  core->has_accepted = 0;
  core->highest_seq = 0;
  core->now_us = INT64_MIN;
  core->next_meas_seq = 1;
  return AEMC_MCU_ACCEPTED;
}

/* ---- the buffer (CommandBuffer's members, one for one) ---- */

static aemc_mcu_status check_cmd(const aemc_mcu_core* c, const aemc_mcu_cmd* cmd) {
  if (cmd->nu != c->config.nu) return AEMC_MCU_ERR_NU;
  if (!all_finite(cmd->u, cmd->nu)) return AEMC_MCU_ERR_NON_FINITE;
  if (cmd->apply_at_us < 0) return AEMC_MCU_ERR_APPLY_AT;
  if (cmd->valid_us <= 0) return AEMC_MCU_ERR_VALID;
  if (cmd->horizon_len > c->config.max_horizon) return AEMC_MCU_ERR_HORIZON_TOO_LONG;
  if (cmd->horizon_dt_us < 0 || (cmd->horizon_len > 0 && cmd->horizon_dt_us == 0)) {
    return AEMC_MCU_ERR_HORIZON_DT;
  }
  if (!all_finite(cmd->horizon, cmd->horizon_len * cmd->nu)) return AEMC_MCU_ERR_NON_FINITE;
  return AEMC_MCU_ACCEPTED;
}

static size_t end_steps(const aemc_mcu_core* c, int64_t dt_us, size_t horizon_len) {
  if (horizon_len == 0 || c->config.end_of_horizon == AEMC_MCU_HOLD) return 0;
  if (c->config.end_of_horizon == AEMC_MCU_SAFE || c->config.ramp_us <= dt_us) return 1;
  /* The first step m with m dt >= ramp_us applies the safe command. */
  return (size_t)((c->config.ramp_us + dt_us - 1) / dt_us);
}

static int64_t entry_time(const aemc_mcu_slot* s, size_t index) {
  return sat_add(s->ref_us, sat_mul((int64_t)index, s->dt_us));
}

static size_t index_at(const aemc_mcu_slot* s, int64_t t_us) {
  int64_t q;
  if (s->horizon_len == 0 || t_us < s->ref_us) return 0;
  if (s->ref_us < 0 && t_us > INT64_MAX + s->ref_us) return s->last_index; /* t - ref overflows */
  q = (t_us - s->ref_us) / s->dt_us;
  return q >= (int64_t)s->last_index ? s->last_index : (size_t)q;
}

static void set_current(aemc_mcu_core* c, const aemc_mcu_slot* s, size_t index) {
  const size_t nu = c->config.nu;
  const size_t entry = index < s->horizon_len ? index : s->horizon_len;
  const aemc_mcu_real* first = s->values + entry * nu;
  aemc_mcu_real frac;
  size_t j;
  c->applied.horizon_index = entry;
  c->applied.end_step = index - entry;
  if (index == entry) {
    copy_reals(c->current, first, nu);
    return;
  }
  /* Ramp step m = index - H: the line from the last entry to the safe command, taken at the end
   * of step m; kSafe and the last step: safe. Same operations, in the same order, as the C++. */
  if (c->config.end_of_horizon == AEMC_MCU_RAMP && c->config.ramp_us > 0) {
    frac =
        (aemc_mcu_real)(index - entry) * (aemc_mcu_real)s->dt_us / (aemc_mcu_real)c->config.ramp_us;
  } else {
    frac = 1;
  }
  for (j = 0; j < nu; ++j) {
    const aemc_mcu_real last = first[j];
    c->current[j] = frac < 1 ? last + (c->config.safe_u[j] - last) * frac : c->config.safe_u[j];
  }
}

int64_t aemc_mcu_next_change_us(const aemc_mcu_core* c) {
  int64_t next = AEMC_MCU_NEVER;
  size_t i;
  for (i = 0; i < slot_count(c); ++i) {
    if (c->slots[i].pending && c->slots[i].effect_us < next) next = c->slots[i].effect_us;
  }
  if (c->active != AEMC_MCU_NONE && !c->applied.fallback) {
    const aemc_mcu_slot* a = &c->slots[c->active];
    const size_t index = c->applied.horizon_index + c->applied.end_step;
    if (a->expiry_us < next) next = a->expiry_us;
    if (index < a->last_index) {
      const int64_t t = entry_time(a, index + 1);
      if (t < next) next = t;
    }
  }
  return next;
}

size_t aemc_mcu_pending(const aemc_mcu_core* c) {
  size_t i, n = 0;
  for (i = 0; i < slot_count(c); ++i) n += c->slots[i].pending ? 1u : 0u;
  return n;
}

static void count_step(aemc_mcu_core* c, const aemc_mcu_slot* s, size_t index) {
  if (index >= 1 && index <= s->horizon_len) ++c->counters.horizon_steps_used;
  /* The rule takes over once per command, also when a late command starts in it. */
  if (index > s->horizon_len && c->applied.end_step == 0) ++c->counters.horizon_ends;
}

static void activate(aemc_mcu_core* c, size_t slot, int64_t t_us) {
  const aemc_mcu_slot* s = &c->slots[slot];
  const size_t k = index_at(s, t_us);
  c->active = slot;
  c->applied.has_command = 1;
  c->applied.seq = s->seq;
  c->applied.t_us = t_us;
  c->applied.fallback = 0;
  c->applied.since_us = t_us;
  c->applied.end_step = 0; /* a new command: its rule has not taken over yet */
  count_step(c, s, k);
  if (s->late) ++c->counters.late_applied;
  set_current(c, s, k);
}

static void process(aemc_mcu_core* c, int64_t t_us) {
  const size_t n = slot_count(c);
  int64_t next;
  for (next = aemc_mcu_next_change_us(c); next <= t_us && next != AEMC_MCU_NEVER;
       next = aemc_mcu_next_change_us(c)) {
    /* Activations due now, oldest effect time first, then lowest seq. */
    for (;;) {
      size_t best = AEMC_MCU_NONE, i;
      for (i = 0; i < n; ++i) {
        const aemc_mcu_slot* s = &c->slots[i];
        if (!s->pending || s->effect_us > next) continue;
        if (best == AEMC_MCU_NONE || s->effect_us < c->slots[best].effect_us ||
            (s->effect_us == c->slots[best].effect_us && s->seq < c->slots[best].seq)) {
          best = i;
        }
      }
      if (best == AEMC_MCU_NONE) break;
      c->slots[best].pending = 0;
      if (c->active != AEMC_MCU_NONE && c->slots[best].seq <= c->slots[c->active].seq) {
        ++c->counters.superseded;
        continue;
      }
      activate(c, best, c->slots[best].effect_us);
    }
    /* Then expiry or the next horizon entry of the command in force. */
    if (c->active != AEMC_MCU_NONE && !c->applied.fallback) {
      const aemc_mcu_slot* a = &c->slots[c->active];
      const size_t index = c->applied.horizon_index + c->applied.end_step;
      if (next >= a->expiry_us) {
        c->applied.fallback = 1;
        c->applied.since_us = next;
        ++c->counters.fallbacks;
        copy_reals(c->current, c->config.safe_u, c->config.nu);
      } else if (index < a->last_index && next >= entry_time(a, index + 1)) {
        c->applied.since_us = next;
        count_step(c, a, index + 1);
        set_current(c, a, index + 1);
      }
    }
  }
}

static void advance(aemc_mcu_core* c, int64_t t_us) {
  if (t_us < c->now_us) t_us = c->now_us;
  process(c, t_us);
  c->now_us = t_us;
}

const aemc_mcu_real* aemc_mcu_tick(aemc_mcu_core* core, int64_t now_us) {
  advance(core, now_us);
  return core->current;
}

const aemc_mcu_real* aemc_mcu_current(const aemc_mcu_core* core) { return core->current; }

void aemc_mcu_shift_clock(aemc_mcu_core* c, int64_t delta_us) {
  size_t i;
  for (i = 0; i < slot_count(c); ++i) {
    c->slots[i].ref_us += delta_us;
    c->slots[i].effect_us += delta_us;
    c->slots[i].expiry_us += delta_us;
  }
  c->applied.t_us += delta_us;
  c->applied.since_us += delta_us;
  if (c->now_us != INT64_MIN) c->now_us += delta_us;
}

aemc_mcu_status aemc_mcu_submit(aemc_mcu_core* c, const aemc_mcu_cmd* cmd, int64_t now_us) {
  aemc_mcu_status st;
  int64_t arrival, ref, expiry;
  size_t free_slot = AEMC_MCU_NONE, i;
  aemc_mcu_slot* s;
  if (c == NULL || cmd == NULL) return AEMC_MCU_ERR_NULL;
  advance(c, now_us);
  st = check_cmd(c, cmd);
  if (st != AEMC_MCU_ACCEPTED) {
    ++c->counters.invalid;
    return st;
  }
  if (c->has_accepted && cmd->seq <= c->highest_seq) {
    ++c->counters.stale;
    return AEMC_MCU_STALE;
  }
  arrival = c->now_us;
  ref = cmd->apply_at_us != 0 ? cmd->apply_at_us : arrival;
  expiry = sat_add(ref, cmd->valid_us);
  if (arrival >= expiry) {
    ++c->counters.expired;
    return AEMC_MCU_EXPIRED;
  }
  ++c->counters.accepted;
  c->has_accepted = 1;
  c->highest_seq = cmd->seq;

  if (aemc_mcu_pending(c) >= c->config.max_pending) { /* full: drop the least recent waiting */
    for (i = 0; i < slot_count(c); ++i) {
      if (c->slots[i].pending &&
          (free_slot == AEMC_MCU_NONE || c->slots[i].seq < c->slots[free_slot].seq)) {
        free_slot = i;
      }
    }
    ++c->counters.overflow;
  } else {
    for (i = 0; i < slot_count(c); ++i) {
      if (i != c->active && !c->slots[i].pending) {
        free_slot = i;
        break;
      }
    }
  }
  s = &c->slots[free_slot];
  s->seq = cmd->seq;
  s->ref_us = ref;
  s->effect_us = arrival > ref ? arrival : ref;
  s->expiry_us = expiry;
  s->dt_us = cmd->horizon_dt_us;
  s->horizon_len = cmd->horizon_len;
  s->last_index = cmd->horizon_len + end_steps(c, cmd->horizon_dt_us, cmd->horizon_len);
  s->late = (unsigned char)(cmd->apply_at_us != 0 && arrival > cmd->apply_at_us);
  s->pending = 1;
  copy_reals(s->values, cmd->u, c->config.nu);
  copy_reals(s->values + c->config.nu, cmd->horizon, cmd->horizon_len * c->config.nu);
  process(c, arrival); /* takes effect now if due now */
  return AEMC_MCU_ACCEPTED;
}

/* ---- echo and seq (PlantStation::Sample) ---- */

void aemc_mcu_sample(aemc_mcu_core* c, int64_t now_us, aemc_mcu_meas_header* out) {
  advance(c, now_us);
  out->seq = c->next_meas_seq++;
  out->t_us = c->now_us;
  out->has_applied = c->applied.has_command && !c->applied.fallback;
  out->applied_seq = out->has_applied ? c->applied.seq : 0;
  out->applied_t_us = out->has_applied ? c->applied.t_us : 0;
}

const aemc_mcu_applied* aemc_mcu_get_applied(const aemc_mcu_core* c) { return &c->applied; }
const aemc_mcu_counters* aemc_mcu_get_counters(const aemc_mcu_core* c) { return &c->counters; }
int64_t aemc_mcu_now_us(const aemc_mcu_core* c) { return c->now_us; }
