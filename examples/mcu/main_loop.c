/* The main loop of a microcontroller plant on aemc_mcu, run on the host: the firmware part
 * (firmware_step, what docs/mcu.md shows) calls only the core and five platform hooks; the
 * platform part below simulates them (a clock, a first-order plant, and an MQTT link to a toy
 * server that answers each meas payload with a cmd payload with a horizon, then stops at 1 s).
 * Commands are decoded and measurements encoded with aemc_mcu_codec.
 *
 * Built and run by ctest (mcu_main_loop_example): it exits with 0 only if the commands were
 * applied at their apply times and echoed, and once the server stopped the horizon ran out, the
 * ramp went to the safe command and the validity's end fell back to it at the instant the last
 * command set (apply_at_us + valid_us). */
#include <stdio.h>
#include <string.h>

#include "aemc_mcu.h"
#include "aemc_mcu_codec.h"

/* ---- platform hooks (on a board: a timer, the ADC/DAC or PWM, the MQTT client) ---- */
static int64_t platform_now_us(void);
static double platform_read_sensor(void);
static void platform_write_actuators(const aemc_mcu_real* u);
/* The next cmd payload the MQTT receive callback queued, with the plant time it arrived. */
static int platform_take_payload(char* buf, size_t cap, size_t* len, int64_t* arrival_us);
/* Publishes a meas payload, QoS 0, not retained. */
static void platform_publish(const char* payload, size_t len);

/* ---- firmware ---- */
#define SAMPLE_PERIOD_US 10000 /* 100 Hz */

static aemc_mcu_core core; /* static RAM: 3144 B with the defaults on Cortex-M (docs/mcu.md) */
static aemc_mcu_config config;
static aemc_mcu_cmd cmd; /* decoded into; static, not on the stack (576 B with the defaults) */
static char payload[AEMC_MCU_MAX_PAYLOAD];
static int64_t next_sample_us;
static unsigned decode_errors;

static int firmware_init(void) {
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
  size_t len;
  int64_t arrival, wake;
  while (platform_take_payload(payload, sizeof payload, &len, &arrival)) {
    if (aemc_mcu_decode_cmd(payload, len, &config, &cmd, NULL) != AEMC_MCU_DECODED) {
      ++decode_errors; /* refused by the protocol's rules: nothing changes */
      continue;
    }
    /* Refused commands are counted in the core (aemc_mcu_get_counters); nothing else to do. */
    (void)aemc_mcu_submit(&core, &cmd, arrival);
  }
  platform_write_actuators(aemc_mcu_tick(&core, now));
  if (now >= next_sample_us) {
    aemc_mcu_meas_header h;
    const double y = platform_read_sensor();
    aemc_mcu_sample(&core, now, &h);
    len = aemc_mcu_encode_meas(&h, &y, 1, 0, payload, sizeof payload);
    if (len > 0) platform_publish(payload, len);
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
  char text[1024];
  size_t len;
  int64_t deliver_us;
} queue[QUEUE];
static size_t queued;
static uint64_t server_seq = 1000;
static int64_t last_apply_at, last_valid;
static unsigned samples, echoed, writes, unechoed_while_served, unreadable, stray;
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

static int platform_take_payload(char* buf, size_t cap, size_t* len, int64_t* arrival_us) {
  size_t i;
  for (i = 0; i < queued; ++i) {
    if (queue[i].deliver_us <= sim_now && queue[i].len <= cap) {
      memcpy(buf, queue[i].text, queue[i].len);
      *len = queue[i].len;
      *arrival_us = queue[i].deliver_us;
      queue[i] = queue[--queued];
      return 1;
    }
  }
  return 0;
}

/* The toy server: reads seq, t_us, y and the echo back from the meas text, and answers with a
 * proportional law towards r = 1, applied 10 ms after the sample, with a plan of 4 more steps of
 * 10 ms and a validity of 300 ms. Every 7th command goes out with a stray field, which the
 * firmware's decoder must refuse. */
static void platform_publish(const char* text, size_t len) {
  unsigned long long seq, applied_seq;
  long long t_us, applied_t;
  double y;
  const double e = 1.0;
  char* out;
  int n;
  (void)len;
  ++samples;
  if (sscanf(text,
             "{\"applied\":{\"seq\":%llu,\"t_us\":%lld},\"seq\":%llu,\"t_us\":%lld,"
             "\"v\":1,\"y\":[%lf]}",
             &applied_seq, &applied_t, &seq, &t_us, &y) == 5) {
    ++echoed;
    last_echo_us = (int64_t)t_us;
  } else if (sscanf(text, "{\"seq\":%llu,\"t_us\":%lld,\"v\":1,\"y\":[%lf]}", &seq, &t_us, &y) ==
             3) {
    if (t_us >= 15000 && t_us < SERVER_STOP_US) ++unechoed_while_served;
  } else {
    printf("unreadable meas %s\n", text);
    ++unreadable;
    return;
  }
  if (sim_now >= SERVER_STOP_US || queued == QUEUE) return;
  out = queue[queued].text;
  ++server_seq;
  last_apply_at = (int64_t)t_us + 10000;
  last_valid = 300000;
  n = snprintf(out, sizeof queue[queued].text,
               "{\"apply_at_us\":%lld,\"horizon\":{\"dt_us\":10000,\"u\":[[%.17g],[%.17g],"
               "[%.17g],[%.17g]]},\"in_reply_to\":%llu,\"seq\":%llu,\"t_us\":%lld,\"u\":[%.17g],"
               "\"v\":1,\"valid_us\":%lld%s}",
               (long long)last_apply_at, 1.6 * e * (1 - y), 1.2 * e * (1 - y), 0.8 * e * (1 - y),
               0.4 * e * (1 - y), seq, (unsigned long long)server_seq, (long long)sim_now,
               2.0 * e * (1 - y), (long long)last_valid, server_seq % 7 == 3 ? ",\"x\":1" : "");
  if (server_seq % 7 == 3) ++stray;
  queue[queued].len = (size_t)n;
  queue[queued++].deliver_us = sim_now + UPLINK_US + DOWNLINK_US;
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
      "samples %u (echoed %u), refused by the decoder %u, accepted %lu, late %lu, horizon steps "
      "%lu, horizon ends %lu, fallbacks %lu, last actuator change at %ld us, y = %.3f\n",
      samples, echoed, decode_errors, (unsigned long)n->accepted, (unsigned long)n->late_applied,
      (unsigned long)n->horizon_steps_used, (unsigned long)n->horizon_ends,
      (unsigned long)n->fallbacks, (long)last_write_us, plant_y);
  /* Every command the server sent was decoded and accepted on time, but the stray ones. */
  if (unreadable != 0) return fail("a meas the server could not read");
  if (decode_errors != stray || stray == 0) return fail("the stray commands refused");
  if (n->accepted != server_seq - 1000 - stray || n->late_applied != 0) return fail("accepted");
  /* Commands replace each other every 10 ms; a refused one leaves the previous one's first
   * horizon step in force, and after the server stopped the last one runs its horizon out. */
  if (n->horizon_steps_used != stray + 4) return fail("horizon steps");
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
