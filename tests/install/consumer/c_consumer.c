/* C consumer of the installed package: a station from JSON, one command, the command in force
 * and a measurement payload, through aemc/plant_c.h only. */
#include <stdio.h>
#include <string.h>

#include "aemc/plant_c.h"

int main(void) {
  static const char config[] = "{\"command_buffer\": {\"nu\": 1, \"safe_u\": [0.0]}}";
  static const char cmd[] =
      "{\"v\":1,\"seq\":1,\"in_reply_to\":1,\"t_us\":0,\"apply_at_us\":0,\"u\":[1.5],"
      "\"valid_us\":1000}";
  aemc_station* s = NULL;
  aemc_submit_result r;
  double u = 0.0, y = 0.5;
  char meas[256];
  if (aemc_api_version() != AEMC_C_API_VERSION) return 1;
  if (aemc_station_create_json(config, strlen(config), &s) != AEMC_OK) {
    fprintf(stderr, "create: %s\n", aemc_last_error());
    return 2;
  }
  if (aemc_station_on_command(s, cmd, strlen(cmd), 100, &r) != AEMC_OK ||
      r != AEMC_SUBMIT_ACCEPTED) {
    return 3;
  }
  if (aemc_station_command(s, 200, &u, 1) != AEMC_OK || u != 1.5) return 4;
  if (aemc_station_sample(s, 300, &y, 1, 0, meas, sizeof meas, NULL) != AEMC_OK) return 5;
  if (strcmp(meas,
             "{\"applied\":{\"seq\":1,\"t_us\":100},\"seq\":1,\"t_us\":300,\"v\":1,"
             "\"y\":[0.5]}") != 0) {
    fprintf(stderr, "meas: %s\n", meas);
    return 6;
  }
  aemc_station_destroy(s);
  printf("c_consumer: ok\n");
  return 0;
}
