/* A C driver of the C API for the agreement test: runs a list of events through a station
 * created from JSON and records what every call returned. Shared by C and C++. */
#ifndef AEMC_TESTS_PLANT_C_DRIVER_H
#define AEMC_TESTS_PLANT_C_DRIVER_H

#include <stddef.h>
#include <stdint.h>

#include "aemc/plant_c.h"

#ifdef __cplusplus
extern "C" {
#endif

enum drive_kind { DRIVE_COMMAND_PAYLOAD, DRIVE_U_NOW, DRIVE_SAMPLE, DRIVE_STEP_CLOCK };

typedef struct drive_event {
  int kind;            /* a drive_kind */
  int64_t t_us;        /* host time (DRIVE_STEP_CLOCK: the step) */
  const char* payload; /* DRIVE_COMMAND_PAYLOAD */
  size_t len;
  double y[4]; /* DRIVE_SAMPLE: ny values */
} drive_event;

typedef struct drive_output {
  int status;  /* what the call returned */
  int result;  /* DRIVE_COMMAND_PAYLOAD on AEMC_OK: the aemc_submit_result */
  double u[3]; /* the command in force after the event (nu values) */
  int64_t next_event_us;
  char meas[512]; /* DRIVE_SAMPLE on AEMC_OK */
  aemc_applied applied;
} drive_output;

/* 0 on success, -1 if the station could not be created (aemc_last_error() says why). */
int drive_station(const char* config_json, const drive_event* events, size_t n, drive_output* out,
                  aemc_counters* counters);

#ifdef __cplusplus
}
#endif

#endif
