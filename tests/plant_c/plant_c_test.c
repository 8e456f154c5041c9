/* The C API from C: a scripted command stream with expectations worked out by hand from the
 * command buffer's rules (plant/include/aemc/plant/command_buffer.h), and bad input (NULL
 * handles, malformed payloads, wrong sizes) that must give error codes and leave the station
 * as it was. Compiled as C99; exits non-zero on the first failed group. */
#include "aemc/plant_c.h"

#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

static int failures = 0;

#define CHECK(cond)                                                            \
  do {                                                                         \
    if (!(cond)) {                                                             \
      fprintf(stderr, "%s:%d: CHECK failed: %s\n", __FILE__, __LINE__, #cond); \
      ++failures;                                                              \
    }                                                                          \
  } while (0)
#define CHECK_STATUS(call, want)                                                                  \
  do {                                                                                            \
    aemc_status got_ = (call);                                                                    \
    if (got_ != (want)) {                                                                         \
      fprintf(stderr, "%s:%d: %s gave %s, want %s (last error: %s)\n", __FILE__, __LINE__, #call, \
              aemc_status_name(got_), aemc_status_name(want), aemc_last_error());                 \
      ++failures;                                                                                 \
    }                                                                                             \
  } while (0)

/* nu = 1, ny = 1, horizon kept for up to 4 entries, hold after the horizon, safe u = 0.5, the
 * plant clock 1000 us ahead of host time. */
static const char kConfig[] =
    "{\"command_buffer\": {\"nu\": 1, \"max_horizon\": 4, \"max_pending\": 4,"
    " \"safe_u\": [0.5], \"end_of_horizon\": \"hold\"},"
    " \"ny\": 1, \"plant_clock_offset_us\": 1000}";

static aemc_station* make_station(const char* json) {
  aemc_station* s = NULL;
  CHECK_STATUS(aemc_station_create_json(json, strlen(json), &s), AEMC_OK);
  CHECK(s != NULL);
  return s;
}

static double command_at(aemc_station* s, int64_t t_us) {
  double u = NAN;
  CHECK_STATUS(aemc_station_command(s, t_us, &u, 1), AEMC_OK);
  return u;
}

static int submit(aemc_station* s, const char* payload, int64_t t_us) {
  aemc_submit_result r = (aemc_submit_result)-1;
  CHECK_STATUS(aemc_station_on_command(s, payload, strlen(payload), t_us, &r), AEMC_OK);
  return (int)r;
}

static void sample_is(aemc_station* s, int64_t t_us, double y, const char* want) {
  char buf[512];
  size_t len = 0;
  CHECK_STATUS(aemc_station_sample(s, t_us, &y, 1, 0, buf, sizeof buf, &len), AEMC_OK);
  CHECK(len == strlen(want));
  if (strcmp(buf, want) != 0) {
    fprintf(stderr, "sample at %lld: got %s, want %s\n", (long long)t_us, buf, want);
    ++failures;
  }
}

static void test_scripted_stream(void) {
  aemc_station* s = make_station(kConfig);
  int64_t next = 0;
  aemc_applied a;
  aemc_counters c;

  /* Before any command: the safe command, no echo; stamp = host + 1000. */
  CHECK(command_at(s, 0) == 0.5);
  sample_is(s, 0, 0.25, "{\"seq\":1,\"t_us\":1000,\"v\":1,\"y\":[0.25]}");

  /* Seq 1: apply at plant 11000 (host 10000), u 2, then 3 from plant 12000 and 4 from 13000,
   * held until plant 11000 + 5000 = 16000 (host 15000), then the safe command. */
  CHECK(submit(s,
               "{\"v\":1,\"seq\":1,\"in_reply_to\":1,\"t_us\":500,\"apply_at_us\":11000,"
               "\"u\":[2.0],\"horizon\":{\"dt_us\":1000,\"u\":[[3.0],[4.0]]},\"valid_us\":5000}",
               2000) == AEMC_SUBMIT_ACCEPTED);
  CHECK(command_at(s, 5000) == 0.5);
  CHECK_STATUS(aemc_station_next_event_us(s, &next), AEMC_OK);
  CHECK(next == 10000);
  CHECK(command_at(s, 10000) == 2.0);
  CHECK(command_at(s, 11000) == 3.0);
  CHECK(command_at(s, 12500) == 4.0);
  sample_is(s, 12500, 1.5,
            "{\"applied\":{\"seq\":1,\"t_us\":11000},\"seq\":2,\"t_us\":13500,\"v\":1,"
            "\"y\":[1.5]}");
  CHECK_STATUS(aemc_station_applied(s, &a), AEMC_OK);
  CHECK(a.has_command == 1 && a.fallback == 0 && a.seq == 1 && a.t_us == 11000);
  CHECK(a.horizon_index == 2 && a.since_us == 13000);
  CHECK(command_at(s, 14999) == 4.0);
  CHECK(command_at(s, 15000) == 0.5);
  CHECK_STATUS(aemc_station_applied(s, &a), AEMC_OK);
  CHECK(a.fallback == 1 && a.seq == 1);
  /* In fallback no command is in force: no echo. */
  sample_is(s, 15000, -1.0, "{\"seq\":3,\"t_us\":16000,\"v\":1,\"y\":[-1.0]}");

  /* The same seq again: stale. An apply time long past with a short validity: expired. */
  CHECK(submit(s,
               "{\"v\":1,\"seq\":1,\"in_reply_to\":1,\"t_us\":500,\"apply_at_us\":11000,"
               "\"u\":[2.0],\"valid_us\":5000}",
               15500) == AEMC_SUBMIT_STALE);
  CHECK(submit(s,
               "{\"v\":1,\"seq\":2,\"in_reply_to\":2,\"t_us\":600,\"apply_at_us\":1000,"
               "\"u\":[9.0],\"valid_us\":100}",
               16000) == AEMC_SUBMIT_EXPIRED);
  /* apply_at_us 0: on arrival (host 20000 = plant 21000), for 1000 us. */
  CHECK(submit(s,
               "{\"v\":1,\"seq\":3,\"in_reply_to\":3,\"t_us\":700,\"apply_at_us\":0,"
               "\"u\":[-2.0],\"valid_us\":1000}",
               20000) == AEMC_SUBMIT_ACCEPTED);
  CHECK(command_at(s, 20000) == -2.0);
  CHECK(command_at(s, 21000) == 0.5);

  CHECK_STATUS(aemc_station_counters(s, &c), AEMC_OK);
  CHECK(c.accepted == 2 && c.stale == 1 && c.expired == 1 && c.invalid == 0);
  CHECK(c.fallbacks == 2 && c.horizon_steps_used == 2 && c.samples == 3);
  CHECK(c.decode_rejected == 0 && c.bad_calls == 0);
  aemc_station_destroy(s);
}

static void test_struct_config_and_ticks(void) {
  aemc_station_config cfg;
  aemc_station* s = NULL;
  const double safe[2] = {1.0, -1.0};
  double u[2] = {0.0, 0.0};
  double y[2] = {0.125, 3.0};
  char buf[512];
  size_t len = 0, nu = 0, ny = 0;
  aemc_station_config_init(&cfg);
  CHECK(cfg.nu == 1 && cfg.ny == 1 && cfg.max_pending == 16 && cfg.max_horizon == 32);
  CHECK(cfg.end_of_horizon == AEMC_EOH_RAMP && cfg.ramp_us == 200000);
  cfg.nu = 2;
  cfg.ny = 2;
  cfg.safe_u = safe;
  CHECK_STATUS(aemc_station_create(&cfg, &s), AEMC_OK);
  CHECK_STATUS(aemc_station_sizes(s, &nu, &ny), AEMC_OK);
  CHECK(nu == 2 && ny == 2);
  CHECK_STATUS(aemc_station_command(s, 0, u, 2), AEMC_OK);
  CHECK(u[0] == 1.0 && u[1] == -1.0);
  CHECK_STATUS(aemc_station_sample_ticks(s, 10, 65535u, y, 2, 3, buf, sizeof buf, &len), AEMC_OK);
  CHECK(strcmp(buf, "{\"ch\":3,\"seq\":1,\"ticks\":65535,\"v\":1,\"y\":[0.125,3.0]}") == 0);
  aemc_station_destroy(s);
}

static int contains(const char* text, const char* part) { return strstr(text, part) != NULL; }

static void test_bad_config(void) {
  aemc_station* s = (aemc_station*)&s; /* must be overwritten with NULL on failure */
  aemc_station_config cfg;
  const char* bad[][2] = {
      {"{", "not JSON"},
      {"[1]", "must be a JSON object"},
      {"{\"nu\": 1}", "station.nu: unknown field"},
      {"{\"command_buffer\": {\"nu\": 4}}", "command_buffer.nu"},
      {"{\"command_buffer\": {\"nu\": 0}}", "command_buffer.nu"},
      {"{\"command_buffer\": {\"max_horizon\": 33}}", "command_buffer.max_horizon"},
      {"{\"command_buffer\": {\"safe_u\": [1, 2]}}", "safe_u"},
      {"{\"command_buffer\": {\"end_of_horizon\": \"later\"}}", "end_of_horizon"},
      {"{\"ny\": 5}", "station.ny"},
      {"{\"max_payload_bytes\": 0}", "station.max_payload_bytes"},
  };
  size_t i;
  for (i = 0; i < sizeof bad / sizeof bad[0]; ++i) {
    s = (aemc_station*)&s;
    CHECK_STATUS(aemc_station_create_json(bad[i][0], strlen(bad[i][0]), &s), AEMC_ERR_CONFIG);
    CHECK(s == NULL);
    if (!contains(aemc_last_error(), bad[i][1])) {
      fprintf(stderr, "config %s: message '%s' does not name '%s'\n", bad[i][0], aemc_last_error(),
              bad[i][1]);
      ++failures;
    }
  }
  CHECK_STATUS(aemc_station_create_json(NULL, 0, &s), AEMC_ERR_NULL);
  CHECK_STATUS(aemc_station_create_json("{}", 2, NULL), AEMC_ERR_NULL);
  CHECK_STATUS(aemc_station_create(NULL, &s), AEMC_ERR_NULL);
  aemc_station_config_init(&cfg);
  cfg.end_of_horizon = 7;
  CHECK_STATUS(aemc_station_create(&cfg, &s), AEMC_ERR_CONFIG);
  CHECK(contains(aemc_last_error(), "end_of_horizon = 7"));
  aemc_station_config_init(&cfg);
  cfg.nu = 9; /* checked before safe_u is read */
  CHECK_STATUS(aemc_station_create(&cfg, &s), AEMC_ERR_CONFIG);
  CHECK(contains(aemc_last_error(), "command_buffer.nu = 9"));
  aemc_station_config_init(&cfg);
  cfg.ramp_us = -1;
  CHECK_STATUS(aemc_station_create(&cfg, &s), AEMC_ERR_CONFIG);
  CHECK(contains(aemc_last_error(), "ramp_us"));
}

static void test_null_handles(void) {
  double u = 0.0;
  char buf[512];
  size_t n = 0;
  int64_t t = 0;
  uint64_t seq = 0;
  aemc_applied a;
  aemc_counters c;
  aemc_submit_result r;
  CHECK_STATUS(aemc_station_on_command(NULL, "{}", 2, 0, &r), AEMC_ERR_NULL);
  CHECK_STATUS(aemc_station_advance(NULL, 0), AEMC_ERR_NULL);
  CHECK_STATUS(aemc_station_command(NULL, 0, &u, 1), AEMC_ERR_NULL);
  CHECK_STATUS(aemc_station_next_event_us(NULL, &t), AEMC_ERR_NULL);
  CHECK_STATUS(aemc_station_applied(NULL, &a), AEMC_ERR_NULL);
  CHECK_STATUS(aemc_station_counters(NULL, &c), AEMC_ERR_NULL);
  CHECK_STATUS(aemc_station_next_seq(NULL, &seq), AEMC_ERR_NULL);
  CHECK_STATUS(aemc_station_sizes(NULL, &n, &n), AEMC_ERR_NULL);
  CHECK_STATUS(aemc_station_sample(NULL, 0, &u, 1, 0, buf, sizeof buf, &n), AEMC_ERR_NULL);
  CHECK_STATUS(aemc_station_sample_ticks(NULL, 0, 1, &u, 1, 0, buf, sizeof buf, &n), AEMC_ERR_NULL);
  CHECK_STATUS(aemc_station_step_clock(NULL, 1), AEMC_ERR_NULL);
  CHECK(strcmp(aemc_station_last_error(NULL), "") == 0);
  aemc_station_destroy(NULL);
  CHECK(strcmp(aemc_status_name(AEMC_ERR_DECODE), "decode") == 0);
  CHECK(strcmp(aemc_status_name(99), "unknown") == 0);
  CHECK(strcmp(aemc_submit_result_name(AEMC_SUBMIT_STALE), "stale") == 0);
  CHECK(strcmp(aemc_submit_result_name(-1), "unknown") == 0);
  CHECK(aemc_api_version() == AEMC_C_API_VERSION);
}

/* Everything a caller can see of the station, to check that a refused call changed nothing. */
typedef struct {
  aemc_applied applied;
  aemc_counters counters;
  uint64_t next_seq;
  int64_t next_event;
} snapshot;

static snapshot take(aemc_station* s) {
  snapshot p;
  memset(&p, 0, sizeof p);
  CHECK_STATUS(aemc_station_applied(s, &p.applied), AEMC_OK);
  CHECK_STATUS(aemc_station_counters(s, &p.counters), AEMC_OK);
  CHECK_STATUS(aemc_station_next_seq(s, &p.next_seq), AEMC_OK);
  CHECK_STATUS(aemc_station_next_event_us(s, &p.next_event), AEMC_OK);
  return p;
}

/* The same except the error counters, which count the refused calls. */
static int unchanged(snapshot a, snapshot b) {
  a.counters.decode_rejected = b.counters.decode_rejected;
  a.counters.bad_calls = b.counters.bad_calls;
  return memcmp(&a, &b, sizeof a) == 0;
}

static void test_bad_input_leaves_state(void) {
  static const char kSmall[] =
      "{\"command_buffer\": {\"nu\": 1, \"max_horizon\": 2, \"safe_u\": [0.5],"
      " \"end_of_horizon\": \"hold\"}, \"ny\": 1, \"plant_clock_offset_us\": 1000,"
      " \"max_payload_bytes\": 256}";
  aemc_station* s = make_station(kSmall);
  const char* bad[] = {
      "{",
      "[]",
      "{\"v\":2,\"seq\":2,\"in_reply_to\":1,\"t_us\":1,\"apply_at_us\":0,\"u\":[1.0],"
      "\"valid_us\":1000}",
      "{\"v\":1,\"seq\":2,\"in_reply_to\":1,\"t_us\":1,\"apply_at_us\":0,\"u\":[1.0,2.0],"
      "\"valid_us\":1000}",
      "{\"v\":1,\"seq\":2,\"in_reply_to\":1,\"t_us\":1,\"apply_at_us\":0,\"u\":[1.0],"
      "\"valid_us\":1000,\"extra\":1}",
      "{\"v\":1,\"seq\":2,\"in_reply_to\":1,\"t_us\":1,\"apply_at_us\":0,\"u\":[1.0],"
      "\"horizon\":{\"dt_us\":10,\"u\":[[1.0],[1.0],[1.0]]},\"valid_us\":1000}",
      "{\"v\":1,\"seq\":2,\"in_reply_to\":1,\"t_us\":1,\"apply_at_us\":-5,\"u\":[1.0],"
      "\"valid_us\":1000}",
      "{\"v\":1,\"seq\":2,\"in_reply_to\":1,\"t_us\":1,\"apply_at_us\":0,\"u\":[1.0],"
      "\"valid_us\":1000,\"pad\":\"....................................................."
      "..............................................................................."
      "...............................................................................\"}",
  };
  const char* reasons[] = {"malformed_json", "not_object", "wrong_version", "wrong_size",
                           "unknown_field",  "wrong_size", "out_of_range",  "too_large"};
  snapshot before, after;
  double u = 0.0, u2[2] = {0.0, 0.0}, y = 1.0, y_nan = NAN;
  char buf[512];
  size_t len = 0, i;
  aemc_submit_result r = AEMC_SUBMIT_ACCEPTED;
  uint64_t rejected = 0;

  /* A command in force from host 1000 to 11000 (plant 2000 .. 12000). */
  CHECK(submit(s,
               "{\"v\":1,\"seq\":1,\"in_reply_to\":1,\"t_us\":1,\"apply_at_us\":2000,"
               "\"u\":[3.0],\"valid_us\":10000}",
               0) == AEMC_SUBMIT_ACCEPTED);
  CHECK(command_at(s, 1000) == 3.0);
  before = take(s);
  for (i = 0; i < sizeof bad / sizeof bad[0]; ++i) {
    /* Arriving long after the validity: had the station advanced, it would be in fallback. */
    r = (aemc_submit_result)42;
    CHECK_STATUS(aemc_station_on_command(s, bad[i], strlen(bad[i]), 50000, &r), AEMC_ERR_DECODE);
    CHECK((int)r == 42);
    if (!contains(aemc_station_last_error(s), reasons[i])) {
      fprintf(stderr, "payload %zu: message '%s' does not name '%s'\n", i,
              aemc_station_last_error(s), reasons[i]);
      ++failures;
    }
    after = take(s);
    CHECK(unchanged(before, after));
    CHECK(after.counters.decode_rejected == ++rejected);
  }
  CHECK_STATUS(aemc_station_on_command(s, NULL, 5, 0, &r), AEMC_ERR_NULL);
  CHECK_STATUS(aemc_station_on_command(s, "", 0, 0, &r), AEMC_ERR_DECODE);
  ++rejected;

  /* Wrong sizes, bad values, small buffers: refused before anything is taken or advanced. */
  before = take(s);
  CHECK_STATUS(aemc_station_command(s, 50000, u2, 2), AEMC_ERR_SIZE);
  CHECK(contains(aemc_station_last_error(s), "nu is 1"));
  CHECK_STATUS(aemc_station_command(s, 50000, NULL, 1), AEMC_ERR_NULL);
  CHECK_STATUS(aemc_station_sample(s, 50000, u2, 2, 0, buf, sizeof buf, &len), AEMC_ERR_SIZE);
  CHECK_STATUS(aemc_station_sample(s, 50000, &y_nan, 1, 0, buf, sizeof buf, &len),
               AEMC_ERR_INVALID_ARG);
  CHECK(contains(aemc_station_last_error(s), "y[0]"));
  CHECK_STATUS(aemc_station_sample(s, 50000, &y, 1, 16, buf, sizeof buf, &len),
               AEMC_ERR_INVALID_ARG);
  CHECK(contains(aemc_station_last_error(s), "channel = 16"));
  len = 0;
  CHECK_STATUS(aemc_station_sample(s, 50000, &y, 1, 0, buf, 10, &len), AEMC_ERR_BUFFER);
  CHECK(len == aemc_meas_payload_max(1));
  CHECK_STATUS(aemc_station_sample(s, 50000, NULL, 1, 0, buf, sizeof buf, &len), AEMC_ERR_NULL);
  CHECK_STATUS(aemc_station_sample(s, 50000, &y, 1, 0, NULL, sizeof buf, &len), AEMC_ERR_NULL);
  CHECK_STATUS(aemc_station_step_clock(s, -(INT64_C(1) << 60)), AEMC_ERR_INVALID_ARG);
  CHECK_STATUS(aemc_station_step_clock(s, -2500), AEMC_ERR_INVALID_ARG); /* echo t 2000 < 0 */
  /* Host times so large that the plant clock would overflow. */
  CHECK_STATUS(aemc_station_command(s, INT64_MAX, &u, 1), AEMC_ERR_INVALID_ARG);
  CHECK(contains(aemc_station_last_error(s), "t_us = 9223372036854775807"));
  CHECK_STATUS(aemc_station_advance(s, INT64_MIN), AEMC_ERR_INVALID_ARG);
  CHECK_STATUS(aemc_station_sample(s, INT64_MAX, &y, 1, 0, buf, sizeof buf, &len),
               AEMC_ERR_INVALID_ARG);
  CHECK_STATUS(aemc_station_on_command(s, "{}", 2, INT64_MAX, &r), AEMC_ERR_INVALID_ARG);
  after = take(s);
  CHECK(unchanged(before, after));
  CHECK(after.counters.bad_calls == before.counters.bad_calls + 14);
  CHECK(after.counters.decode_rejected == rejected);
  /* Still the command of seq 1 at host 1000. */
  CHECK(command_at(s, 1000) == 3.0);
  CHECK_STATUS(aemc_station_command(s, 1000, &u, 1), AEMC_OK);
  aemc_station_destroy(s);

  /* A plant clock behind host time: a stamp before plant time 0 is refused. */
  s = make_station("{\"plant_clock_offset_us\": -5000}");
  before = take(s);
  CHECK_STATUS(aemc_station_sample(s, 0, &y, 1, 0, buf, sizeof buf, &len), AEMC_ERR_INVALID_ARG);
  CHECK(contains(aemc_station_last_error(s), "must be >= 0"));
  CHECK_STATUS(aemc_station_on_command(s, "{}", 2, 0, &r), AEMC_ERR_INVALID_ARG);
  after = take(s);
  CHECK(unchanged(before, after));
  CHECK_STATUS(aemc_station_sample(s, 5000, &y, 1, 0, buf, sizeof buf, &len), AEMC_OK);
  CHECK(strcmp(buf, "{\"seq\":1,\"t_us\":0,\"v\":1,\"y\":[1.0]}") == 0);
  aemc_station_destroy(s);
}

/* aemc_meas_payload_max() bounds the widest payload: the largest seq and stamps, channel 15,
 * y values with the longest shortest-form text. */
static void test_payload_bound(void) {
  aemc_station* s = make_station(
      "{\"command_buffer\": {\"nu\": 1}, \"ny\": 4, \"plant_clock_offset_us\": 4503599627370496}");
  double y[4] = {-2.2250738585072014e-308, -1.7976931348623157e+308, -4.9406564584124654e-324,
                 -0.00012345678901234567};
  char buf[1024];
  size_t len = 0;
  CHECK_STATUS(aemc_station_sample(s, INT64_C(4503599627370496), y, 4, 15, buf, sizeof buf, &len),
               AEMC_OK);
  CHECK(len + 1 <= aemc_meas_payload_max(4));
  CHECK(strlen(buf) == len);
  aemc_station_destroy(s);
}

int main(void) {
  test_scripted_stream();
  test_struct_config_and_ticks();
  test_bad_config();
  test_null_handles();
  test_bad_input_leaves_state();
  test_payload_bound();
  if (failures != 0) {
    fprintf(stderr, "%d check(s) failed\n", failures);
    return 1;
  }
  printf("plant_c_test: all checks passed\n");
  return 0;
}
