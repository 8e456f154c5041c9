/* aemc_mcu: the plant side of protocol v1 as portable C99 for microcontrollers.
 *
 * The command buffer (apply times, the horizon, validity, the end-of-horizon rule, the safe
 * command, stale / expired / invalid commands, counters), the echo of the command in force and
 * the measurement seq, with the same semantics as the C++ plant::CommandBuffer and
 * loop::PlantStation (tests/mcu checks they agree on random command streams).
 *
 * Fixed storage chosen at compile time (the AEMC_MCU_MAX_* macros below), no heap, no clock of
 * its own (the caller passes a monotonic microsecond clock), no library beyond <stddef.h>,
 * <stdint.h> and <string.h> (and the compiler's own 64-bit arithmetic helpers), never blocks.
 * One core is used from one thread (or from one interrupt priority); it is not re-entrant.
 * docs/mcu.md says how to size it and wire it to an MQTT client. */
#ifndef AEMC_MCU_H
#define AEMC_MCU_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Compile-time capacities; define them (e.g. -DAEMC_MCU_MAX_NU=1) before including this header
 * and when compiling aemc_mcu.c, with the same values. */
#ifndef AEMC_MCU_MAX_NU
#define AEMC_MCU_MAX_NU 2 /* inputs (size of u) */
#endif
#ifndef AEMC_MCU_MAX_HORIZON
#define AEMC_MCU_MAX_HORIZON 32 /* horizon entries kept (protocol default limit: 32) */
#endif
#ifndef AEMC_MCU_MAX_PENDING
#define AEMC_MCU_MAX_PENDING 4 /* accepted commands waiting for their apply time */
#endif
/* The number type of u: double (default, the C++ station's) or float (single-precision FPUs). */
#ifndef AEMC_MCU_REAL
#define AEMC_MCU_REAL double
#endif

#if AEMC_MCU_MAX_NU < 1 || AEMC_MCU_MAX_NU > 64
#error "AEMC_MCU_MAX_NU must be in [1, 64]"
#endif
#if AEMC_MCU_MAX_HORIZON < 0 || AEMC_MCU_MAX_HORIZON > 4096
#error "AEMC_MCU_MAX_HORIZON must be in [0, 4096]"
#endif
#if AEMC_MCU_MAX_PENDING < 1 || AEMC_MCU_MAX_PENDING > 1024
#error "AEMC_MCU_MAX_PENDING must be in [1, 1024]"
#endif

typedef AEMC_MCU_REAL aemc_mcu_real;

/* What the plant applies once a command's horizon has run out while it is still valid
 * (docs/protocol.md, "After the horizon"); must equal the server's command.end_of_horizon. */
typedef enum aemc_mcu_end_of_horizon {
  AEMC_MCU_HOLD = 0, /* keep the last horizon entry until the validity ends */
  AEMC_MCU_RAMP = 1, /* step from the last entry to the safe command over ramp_us */
  AEMC_MCU_SAFE = 2  /* the safe command at once */
} aemc_mcu_end_of_horizon;

/* Every function's result. AEMC_MCU_ACCEPTED is 0; a rejected command or configuration leaves
 * the core as it was (a rejected command only counts itself). */
typedef enum aemc_mcu_status {
  AEMC_MCU_ACCEPTED = 0, /* command accepted / call succeeded */
  AEMC_MCU_STALE,        /* seq <= the highest seq accepted so far */
  AEMC_MCU_EXPIRED,      /* arrived at or after its reference time + valid_us */
  /* Invalid commands (counted as `invalid`): */
  AEMC_MCU_ERR_NU,               /* cmd.nu != the configured nu */
  AEMC_MCU_ERR_NON_FINITE,       /* a NaN or an infinity in u or the horizon */
  AEMC_MCU_ERR_HORIZON_TOO_LONG, /* more horizon entries than config max_horizon */
  AEMC_MCU_ERR_APPLY_AT,         /* apply_at_us < 0 */
  AEMC_MCU_ERR_VALID,            /* valid_us <= 0 */
  AEMC_MCU_ERR_HORIZON_DT,       /* horizon_dt_us < 0, or 0 with a horizon */
  /* Bad arguments and configurations (nothing counted): */
  AEMC_MCU_ERR_NULL,           /* a required pointer is NULL */
  AEMC_MCU_ERR_CONFIG_NU,      /* config nu not in [1, AEMC_MCU_MAX_NU] */
  AEMC_MCU_ERR_CONFIG_HORIZON, /* config max_horizon not in [0, AEMC_MCU_MAX_HORIZON] */
  AEMC_MCU_ERR_CONFIG_PENDING, /* config max_pending not in [1, AEMC_MCU_MAX_PENDING] */
  AEMC_MCU_ERR_CONFIG_SAFE_U,  /* a non-finite safe_u */
  AEMC_MCU_ERR_CONFIG_RULE,    /* end_of_horizon not hold, ramp or safe */
  AEMC_MCU_ERR_CONFIG_RAMP     /* ramp_us not in [0, 3600 s] */
} aemc_mcu_status;

/* A short stable name of a status ("accepted", "stale", "nu", ...). */
const char* aemc_mcu_status_name(aemc_mcu_status s);
/* Whether s is one of the invalid-command codes (what plant::SubmitResult::kInvalid is). */
int aemc_mcu_status_is_invalid(aemc_mcu_status s);

typedef struct aemc_mcu_config {
  size_t nu;          /* inputs, [1, AEMC_MCU_MAX_NU] */
  size_t max_horizon; /* longest horizon accepted, [0, AEMC_MCU_MAX_HORIZON] */
  size_t max_pending; /* commands waiting for their apply time, [1, AEMC_MCU_MAX_PENDING]; when
                         full, the waiting command with the lowest seq is dropped (overflow) */
  aemc_mcu_real safe_u[AEMC_MCU_MAX_NU]; /* applied when nothing valid is in force */
  aemc_mcu_end_of_horizon end_of_horizon;
  int64_t ramp_us; /* AEMC_MCU_RAMP: ramp time [us], [0, 3600 s]; <= horizon dt acts as safe */
} aemc_mcu_config;

/* nu inputs, the compiled capacities, safe_u = 0, ramp over 200 ms (the protocol defaults). */
void aemc_mcu_config_defaults(aemc_mcu_config* config, size_t nu);

/* A command (protocol v1 `cmd`; the wire-only fields in_reply_to and t_us are not needed). */
typedef struct aemc_mcu_cmd {
  uint64_t seq;
  int64_t apply_at_us; /* plant clock; 0 = on arrival */
  size_t nu;           /* values in u and in each horizon entry */
  aemc_mcu_real u[AEMC_MCU_MAX_NU];
  int64_t horizon_dt_us;
  size_t horizon_len; /* entries; > max_horizon is rejected before the values are read */
  /* Entry k (nu values) at horizon[k * nu]: a column-major nu x horizon_len matrix. */
  aemc_mcu_real horizon[AEMC_MCU_MAX_HORIZON > 0 ? AEMC_MCU_MAX_HORIZON* AEMC_MCU_MAX_NU : 1];
  int64_t valid_us;
} aemc_mcu_cmd;

/* What is in force (the fields of plant::AppliedCommand). */
typedef struct aemc_mcu_applied {
  int has_command;      /* 0 until the first command takes effect */
  int fallback;         /* 1: the safe command, nothing valid in force (1 before any command) */
  uint64_t seq;         /* the command in force (or the last one, in fallback) */
  int64_t t_us;         /* plant time it took effect (the echo's t_us) */
  size_t horizon_index; /* 0: u; k: horizon entry k - 1 */
  size_t end_step;      /* 0, or step m of the end-of-horizon rule */
  int64_t since_us;     /* plant time the value now in force took over (fallback: its instant) */
} aemc_mcu_applied;

typedef struct aemc_mcu_counters {
  uint64_t accepted, stale, invalid, expired;
  uint64_t superseded;   /* accepted, never in force: a newer one took effect first */
  uint64_t overflow;     /* accepted, dropped: max_pending were already waiting */
  uint64_t late_applied; /* took effect after its apply_at_us */
  uint64_t fallbacks;    /* validity ran out, the safe command took over */
  uint64_t horizon_steps_used;
  uint64_t horizon_ends; /* the end-of-horizon rule took over (ramp, safe) */
} aemc_mcu_counters;

/* The protocol fields of one measurement besides y and ch: meas.seq, meas.t_us and, when a
 * command is in force, meas.applied = {applied_seq, applied_t_us}. */
typedef struct aemc_mcu_meas_header {
  uint64_t seq;
  int64_t t_us;
  int has_applied;
  uint64_t applied_seq;
  int64_t applied_t_us;
} aemc_mcu_meas_header;

typedef struct aemc_mcu_slot {
  uint64_t seq;
  int64_t ref_us, effect_us, expiry_us, dt_us;
  size_t horizon_len, last_index;
  unsigned char late, pending;
  aemc_mcu_real values[(1 + AEMC_MCU_MAX_HORIZON) * AEMC_MCU_MAX_NU]; /* u, then the horizon */
} aemc_mcu_slot;

/* The whole state; treat the members as private (read them through the functions). Its size,
 * sizeof(aemc_mcu_core), is about (MAX_PENDING + 1) (1 + MAX_HORIZON) MAX_NU sizeof(real). */
typedef struct aemc_mcu_core {
  aemc_mcu_config config;
  aemc_mcu_slot slots[AEMC_MCU_MAX_PENDING + 1]; /* config.max_pending + 1 in use */
  size_t active;                                 /* slot in force, or AEMC_MCU_NONE */
  aemc_mcu_real current[AEMC_MCU_MAX_NU];
  aemc_mcu_applied applied;
  aemc_mcu_counters counters;
  int has_accepted;
  uint64_t highest_seq;
  int64_t now_us;
  uint64_t next_meas_seq;
} aemc_mcu_core;

#define AEMC_MCU_NONE ((size_t)-1)
#define AEMC_MCU_NEVER INT64_MAX

/* Resets the core to the boot state: safe command in force, no command, measurement seq 1.
 * Returns a config error (and leaves the core untouched) if the config is out of range. */
aemc_mcu_status aemc_mcu_init(aemc_mcu_core* core, const aemc_mcu_config* config);

/* A command that arrived at plant time now_us (advances to now_us first). */
aemc_mcu_status aemc_mcu_submit(aemc_mcu_core* core, const aemc_mcu_cmd* cmd, int64_t now_us);

/* Advances to now_us and returns the value in force then (config.nu values, valid until the next
 * call). Times before the latest one seen act at the latest (the clock is taken as monotonic). */
const aemc_mcu_real* aemc_mcu_tick(aemc_mcu_core* core, int64_t now_us);

/* The value in force at the latest time seen, without advancing. */
const aemc_mcu_real* aemc_mcu_current(const aemc_mcu_core* core);

/* The next plant time the value in force changes by itself (a pending command's effect time, a
 * horizon step, the expiry), AEMC_MCU_NEVER if none: sleep until then, then aemc_mcu_tick(). */
int64_t aemc_mcu_next_change_us(const aemc_mcu_core* core);

/* A sample taken at plant time now_us (advances first): the next measurement seq, the stamp
 * (max(now_us, latest time seen)) and the echo of the command in force, none on the safe
 * command (before the first command or after a validity ran out). */
void aemc_mcu_sample(aemc_mcu_core* core, int64_t now_us, aemc_mcu_meas_header* out);

/* The plant clock stepped by delta_us: every time held moves with it (docs/protocol.md: a plant
 * that schedules on a monotonic clock never needs this; one that stamps with a stepping clock
 * calls it on a step so commands keep their real-time instants). */
void aemc_mcu_shift_clock(aemc_mcu_core* core, int64_t delta_us);

const aemc_mcu_applied* aemc_mcu_get_applied(const aemc_mcu_core* core);
const aemc_mcu_counters* aemc_mcu_get_counters(const aemc_mcu_core* core);
/* Accepted commands waiting for their apply time. */
size_t aemc_mcu_pending(const aemc_mcu_core* core);
/* Latest time seen (INT64_MIN before any call). */
int64_t aemc_mcu_now_us(const aemc_mcu_core* core);

#ifdef __cplusplus
}
#endif

#endif /* AEMC_MCU_H */
