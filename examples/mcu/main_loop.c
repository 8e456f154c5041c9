/* The main loop of a microcontroller plant on aemc_mcu, run on the host: the firmware part
 * (firmware_step, what docs/mcu.md shows) calls only the core and five platform hooks; the
 * platform part below simulates them (a clock, a first-order plant, and an MQTT link to a toy
 * server that answers each measurement with a command and a horizon, then stops at 1 s).
 *
 * Built and run by ctest (mcu_main_loop_example): it exits with 0 only if the commands were
 * applied at their apply times and echoed, and once the server stopped the horizon ran out, the
 * ramp went to the safe command and the validity's end fell back to it at the instant the last
 * command set (apply_at_us + valid_us). */
#include <stdio.h>

#include "aemc_mcu.h"

/* ---- platform hooks (on a board: a timer, the ADC/DAC or PWM, the MQTT client) ---- */
static int64_t platform_now_us(void);
static double platform_read_sensor(void);
static void platform_write_actuators(const aemc_mcu_real* u);
/* The next command the MQTT receive callback decoded, with the plant time it arrived. */
static int platform_take_cmd(aemc_mcu_cmd* cmd, int64_t* arrival_us);
/* Encodes meas {v, seq, t_us, y, applied?} and publishes it, QoS 0. */
static void platform_publish_meas(const aemc_mcu_meas_header* h, double y);

/* ---- firmware ---- */
#define SAMPLE_PERIOD_US 10000 /* 100 Hz */

static aemc_mcu_core core; /* static RAM: 3144 B with the defaults on Cortex-M (docs/mcu.md) */
static int64_t next_sample_us;

static int firmware_init(void) {
  aemc_mcu_config config;
  aemc_mcu_config_defaults(&config, 1); /* nu = 1, safe_u = 0, ramp over 200 ms */
  if (aemc_mcu_init(&core, &config) != AEMC_MCU_ACCEPTED) return -1;
  platform_write_actuators(aemc_mcu_current(&core)); /* the safe command from boot on */
  next_sample_us = platform_now_us();
  return 0;
}

/* One pass; returns the plant time to wake up at (the next sample or the next change of the
 * command in force, whichever is first). */
static int64_t firmware_step(void) {
  const int64_t now = platform_now_us();
  aemc_mcu_cmd cmd;
  int64_t arrival, wake;
  while (platform_take_cmd(&cmd, &arrival)) {
    /* Rejected ones are counted in the core (aemc_mcu_get_counters); nothing else to do. */
    (void)aemc_mcu_submit(&core, &cmd, arrival);
  }
  platform_write_actuators(aemc_mcu_tick(&core, now));
  if (now >= next_sample_us) {
    aemc_mcu_meas_header h;
    const double y = platform_read_sensor();
    aemc_mcu_sample(&core, now, &h);
    platform_publish_meas(&h, y);
    next_sample_us += SAMPLE_PERIOD_US;
  }
  wake = aemc_mcu_next_change_us(&core);
  return wake < next_sample_us ? wake : next_sample_us;
}

/* ---- the host platform: simulated time, plant and link ---- */
#define UPLINK_US 2000
#define DOWNLINK_US 3000
#define SERVER_STOP_US 1000000
#define QUEUE 16

static int64_t sim_now;
static double plant_y, plant_u; /* y' = (u - y) / 0.1 s, Euler at each wake-up */
static int64_t plant_t;
static struct {
  aemc_mcu_cmd cmd;
  int64_t deliver_us;
} queue[QUEUE];
static size_t queued;
static uint64_t server_seq = 1000;
static int64_t last_apply_at, last_valid;
static unsigned samples, echoed, writes, unechoed_while_served;
static int64_t last_echo_us = -1;
static int64_t last_write_us;

static int64_t platform_now_us(void) { return sim_now; }
static double platform_read_sensor(void) { return plant_y; }

static void platform_write_actuators(const aemc_mcu_real* u) {
  plant_y += (plant_u - plant_y) * (double)(sim_now - plant_t) / 100000.0;
  plant_t = sim_now;
  if ((double)u[0] != plant_u) {
    ++writes;
    last_write_us = sim_now;
  }
  plant_u = (double)u[0];
}

static int platform_take_cmd(aemc_mcu_cmd* cmd, int64_t* arrival_us) {
  size_t i;
  for (i = 0; i < queued; ++i) {
    if (queue[i].deliver_us <= sim_now) {
      *cmd = queue[i].cmd;
      *arrival_us = queue[i].deliver_us;
      queue[i] = queue[--queued];
      return 1;
    }
  }
  return 0;
}

/* The toy server: a proportional law towards r = 1, applied 10 ms after the sample, with a plan
 * of 4 more steps of 10 ms and a validity of 300 ms. */
static void platform_publish_meas(const aemc_mcu_meas_header* h, double y) {
  size_t k;
  aemc_mcu_cmd* c;
  ++samples;
  if (h->has_applied) {
    ++echoed;
    last_echo_us = h->t_us;
  } else if (h->t_us >= 15000 && h->t_us < SERVER_STOP_US) {
    ++unechoed_while_served; /* from the first apply time on, a command is in force */
  }
  if (sim_now >= SERVER_STOP_US || queued == QUEUE) return;
  c = &queue[queued].cmd;
  queue[queued++].deliver_us = sim_now + UPLINK_US + DOWNLINK_US;
  c->seq = ++server_seq;
  c->apply_at_us = h->t_us + 10000;
  c->nu = 1;
  c->u[0] = (aemc_mcu_real)(2.0 * (1.0 - y));
  c->horizon_dt_us = 10000;
  c->horizon_len = 4;
  for (k = 0; k < 4; ++k)
    c->horizon[k] = (aemc_mcu_real)(2.0 * (1.0 - y) * (0.8 - 0.2 * (double)k));
  c->valid_us = 300000;
  last_apply_at = c->apply_at_us;
  last_valid = c->valid_us;
}

static int fail(const char* what) {
  printf("FAIL: %s\n", what);
  return 1;
}

int main(void) {
  const aemc_mcu_counters* n;
  const aemc_mcu_applied* a;
  sim_now = 5000; /* any epoch >= 0: time since boot */
  plant_t = sim_now;
  if (firmware_init() != 0) return fail("init");
  while (sim_now < 2000000) {
    int64_t wake = firmware_step();
    size_t i;
    for (i = 0; i < queued; ++i) { /* the host also wakes up when a command arrives */
      if (queue[i].deliver_us < wake) wake = queue[i].deliver_us;
    }
    sim_now = wake > sim_now ? wake : sim_now + 1;
  }
  n = aemc_mcu_get_counters(&core);
  a = aemc_mcu_get_applied(&core);
  printf(
      "samples %u (echoed %u), accepted %lu, late %lu, horizon steps %lu, horizon ends %lu, "
      "fallbacks %lu, last actuator change at %ld us, y = %.3f\n",
      samples, echoed, (unsigned long)n->accepted, (unsigned long)n->late_applied,
      (unsigned long)n->horizon_steps_used, (unsigned long)n->horizon_ends,
      (unsigned long)n->fallbacks, (long)last_write_us, plant_y);
  /* Every sample the server answered produced one accepted, on-time command. */
  if (n->accepted != server_seq - 1000 || n->late_applied != 0) return fail("accepted");
  /* Commands replace each other every 10 ms: a horizon step only after the server stopped. */
  if (n->horizon_ends != 1 || n->fallbacks != 1) return fail("one horizon end, one fallback");
  /* Every sample echoes a command from the first apply time (15 ms) until the fallback, none
   * after it. */
  if (unechoed_while_served != 0) return fail("a sample without an echo while served");
  if (last_echo_us >= last_apply_at + last_valid ||
      last_echo_us < last_apply_at + last_valid - SAMPLE_PERIOD_US) {
    return fail("echoes until the fallback");
  }
  if (!a->fallback || a->since_us != last_apply_at + last_valid) return fail("fallback instant");
  if (plant_u != 0.0) return fail("safe command at the end");
  /* The ramp ended on the safe command before the validity (E + 200 ms < apply + 300 ms), so
   * the last change of the actuator is the ramp's last step, not the fallback. */
  if (last_write_us >= last_apply_at + last_valid) return fail("ramp before the fallback");
  printf("OK\n");
  return 0;
}
