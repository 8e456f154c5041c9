/* The C side of the agreement test (plant_c_agreement_test.cpp): every event through the C
 * API, compiled as C. */
#include "plant_c_driver.h"

#include <string.h>

int drive_station(const char* config_json, const drive_event* events, size_t n, drive_output* out,
                  aemc_counters* counters) {
  aemc_station* s = NULL;
  size_t nu = 0, ny = 0, i;
  if (aemc_station_create_json(config_json, strlen(config_json), &s) != AEMC_OK) return -1;
  aemc_station_sizes(s, &nu, &ny);
  for (i = 0; i < n; ++i) {
    const drive_event* e = &events[i];
    drive_output* o = &out[i];
    aemc_submit_result r = AEMC_SUBMIT_ACCEPTED;
    memset(o, 0, sizeof *o);
    o->result = -1;
    switch (e->kind) {
      case DRIVE_COMMAND_PAYLOAD:
        o->status = aemc_station_on_command(s, e->payload, e->len, e->t_us, &r);
        if (o->status == AEMC_OK) o->result = (int)r;
        break;
      case DRIVE_U_NOW:
        o->status = aemc_station_command(s, e->t_us, o->u, nu);
        break;
      case DRIVE_SAMPLE:
        o->status = aemc_station_sample(s, e->t_us, e->y, ny, 0, o->meas, sizeof o->meas, NULL);
        break;
      case DRIVE_STEP_CLOCK:
        o->status = aemc_station_step_clock(s, e->t_us);
        break;
      default:
        o->status = -1;
    }
    /* What the station shows after the event (neither call advances it). */
    aemc_station_applied(s, &o->applied);
    aemc_station_next_event_us(s, &o->next_event_us);
  }
  aemc_station_counters(s, counters);
  aemc_station_destroy(s);
  return 0;
}
