/* C API of the aemc plant station: the plant half of protocol v1 (command buffer, apply times,
 * horizon, validity, safe fallback, echo, measurement seq) and its JSON codec, for C, LabVIEW,
 * MATLAB MEX and Python ctypes users. No MQTT: the caller moves the payloads (docs/c-api.md).
 *
 * Rules shared by every function:
 *  - Handles are opaque; a station is used by one thread at a time (no locking inside).
 *  - Every function returns an aemc_status; AEMC_OK (0) is success. Nothing throws across the
 *    API and nothing aborts on bad input.
 *  - A failing call leaves the station as it was (except for its error counters and last error
 *    message) and leaves the caller's output arguments unwritten unless stated otherwise.
 *  - Times are signed 64-bit microseconds, |t_us| <= 2^62. "Host time" is the caller's monotonic
 *    time axis; the plant clock (stamps, apply_at_us) is host time + plant_clock_offset_us.
 *  - Error messages name the field and the value; aemc_station_last_error() gives the
 *    station's last one, aemc_last_error() the calling thread's last one (also for
 *    aemc_station_create_*, which has no station yet).
 */
#ifndef AEMC_PLANT_C_H
#define AEMC_PLANT_C_H

#include <stddef.h>
#include <stdint.h>

#if defined(_WIN32) && defined(AEMC_C_BUILDING)
#define AEMC_C_API __declspec(dllexport)
#elif defined(_WIN32)
#define AEMC_C_API __declspec(dllimport)
#elif defined(__GNUC__)
#define AEMC_C_API __attribute__((visibility("default")))
#else
#define AEMC_C_API
#endif

#ifdef __cplusplus
extern "C" {
#endif

/** Version of this API; bumped when a function or struct changes incompatibly. */
#define AEMC_C_API_VERSION 1

typedef enum aemc_status {
  AEMC_OK = 0,
  AEMC_ERR_NULL = 1,        /**< a NULL handle or required pointer */
  AEMC_ERR_CONFIG = 2,      /**< the station config is invalid (message names the field) */
  AEMC_ERR_DECODE = 3,      /**< a payload the protocol v1 codec rejects (malformed, sizes) */
  AEMC_ERR_SIZE = 4,        /**< an array length that is not the station's nu or ny */
  AEMC_ERR_BUFFER = 5,      /**< an output buffer too small; *needed tells how many bytes */
  AEMC_ERR_INVALID_ARG = 6, /**< an out-of-range argument (non-finite y, channel > 15, ...) */
  AEMC_ERR_INTERNAL = 7     /**< a failure inside the library (out of memory); see message */
} aemc_status;

/** What the command buffer did with a decoded command (not errors: the protocol's outcomes). */
typedef enum aemc_submit_result {
  AEMC_SUBMIT_ACCEPTED = 0,
  AEMC_SUBMIT_STALE = 1,   /**< seq not above the highest accepted so far */
  AEMC_SUBMIT_INVALID = 2, /**< horizon longer than max_horizon, bad times */
  AEMC_SUBMIT_EXPIRED = 3  /**< arrived at or after its apply time + valid_us */
} aemc_submit_result;

/** After a command's horizon ran out (docs/protocol.md, "After the horizon"). */
typedef enum aemc_end_of_horizon {
  AEMC_EOH_HOLD = 0,
  AEMC_EOH_RAMP = 1,
  AEMC_EOH_SAFE = 2
} aemc_end_of_horizon;

typedef struct aemc_station aemc_station;

/** Station configuration as a struct; aemc_station_config_init() fills the defaults (those of
 *  aemc-plant's command_buffer section, docs/config-plant.md). */
typedef struct aemc_station_config {
  size_t nu;                     /**< inputs, 1..3 (default 1) */
  size_t ny;                     /**< outputs per measurement, 1..4 (default 1) */
  size_t max_horizon;            /**< longest command horizon kept, 0..32 (default 32) */
  size_t max_pending;            /**< commands waiting for their apply time, 1..1024 (16) */
  const double* safe_u;          /**< nu values, or NULL for zeros; copied by create */
  int end_of_horizon;            /**< an aemc_end_of_horizon (default AEMC_EOH_RAMP) */
  int64_t ramp_us;               /**< ramp time of AEMC_EOH_RAMP, 0..3600 s (default 200000) */
  int64_t plant_clock_offset_us; /**< plant clock - host time (default 0) */
  size_t max_payload_bytes;      /**< longer command payloads are rejected, >= 1 (default 4096) */
} aemc_station_config;

/** The command in force, for logs and the caller's own checks. */
typedef struct aemc_applied {
  int has_command;      /**< 0 until the first command takes effect */
  int fallback;         /**< 1: the safe command, nothing valid in force (no echo) */
  uint64_t seq;         /**< seq of the command in force (or of the last one, in fallback) */
  int64_t t_us;         /**< plant time it took effect */
  size_t horizon_index; /**< 0: its u; k >= 1: horizon entry k - 1 */
  size_t end_step;      /**< step of the end-of-horizon rule, 0 within the horizon */
  int64_t since_us;     /**< plant time the value now in force took over */
} aemc_applied;

/** Counters of the station: the command buffer's and the API's own rejections. */
typedef struct aemc_counters {
  uint64_t accepted, stale, invalid, expired, superseded, overflow, late_applied, fallbacks,
      horizon_steps_used, horizon_ends;
  uint64_t decode_rejected; /**< command payloads the codec rejected (AEMC_ERR_DECODE) */
  uint64_t bad_calls;       /**< other failed calls on this station (sizes, arguments, buffers) */
  uint64_t samples;         /**< measurement payloads built */
} aemc_counters;

/** Name of a status ("ok", "null", "config", "decode", "size", "buffer", "invalid_arg",
 *  "internal"); "unknown" for other values. Never NULL. */
AEMC_C_API const char* aemc_status_name(int status);
/** "accepted", "stale", "invalid", "expired"; "unknown" for other values. */
AEMC_C_API const char* aemc_submit_result_name(int result);
/** The calling thread's last error message ("" if none yet). Valid until its next failing
 *  call in this thread. Never NULL. */
AEMC_C_API const char* aemc_last_error(void);
/** AEMC_C_API_VERSION of the library (to check a header against the loaded library). */
AEMC_C_API int aemc_api_version(void);

AEMC_C_API void aemc_station_config_init(aemc_station_config* config);

/** Creates a station from a config struct. On success *out is the new station; on failure
 *  *out is NULL (when out is not NULL) and aemc_last_error() says why. */
AEMC_C_API aemc_status aemc_station_create(const aemc_station_config* config, aemc_station** out);
/** The same from JSON text (len bytes, need not be NUL-terminated): an object with the keys
 *  "command_buffer" (as in aemc-plant's config: nu, max_horizon, max_pending, safe_u,
 *  end_of_horizon "hold"|"ramp"|"safe", ramp_us), "ny", "plant_clock_offset_us",
 *  "max_payload_bytes"; every key optional, unknown keys rejected. */
AEMC_C_API aemc_status aemc_station_create_json(const char* json, size_t len, aemc_station** out);
/** Frees a station; NULL is a no-op. */
AEMC_C_API void aemc_station_destroy(aemc_station* station);

/** The station's last error message ("" if none). Valid until its next failing call or its
 *  destruction. NULL station: "". */
AEMC_C_API const char* aemc_station_last_error(const aemc_station* station);

/** nu and ny of the station. */
AEMC_C_API aemc_status aemc_station_sizes(const aemc_station* station, size_t* nu, size_t* ny);

/** A command payload (protocol v1 "cmd", as received on {prefix}/plant/{id}/cmd) that arrived
 *  at host time t_us: decoded with the station's limits, then offered to the command buffer.
 *  AEMC_OK: decoded, *result (if not NULL) says what the buffer did with it.
 *  AEMC_ERR_DECODE: rejected by the codec, counted, the station untouched (not even advanced).
 *  A retained MQTT message must not be fed (it is stale by construction). */
AEMC_C_API aemc_status aemc_station_on_command(aemc_station* station, const char* payload,
                                               size_t len, int64_t t_us,
                                               aemc_submit_result* result);

/** Advances to host time t_us (times before the latest one act at the latest one). */
AEMC_C_API aemc_status aemc_station_advance(aemc_station* station, int64_t t_us);

/** Advances to host time t_us and writes the command to apply now (nu values) to u. */
AEMC_C_API aemc_status aemc_station_command(aemc_station* station, int64_t t_us, double* u,
                                            size_t nu);

/** Host time of the next change of the command in force (INT64_MAX if none): the time to
 *  wake and call aemc_station_command() again. */
AEMC_C_API aemc_status aemc_station_next_event_us(const aemc_station* station, int64_t* t_us);

AEMC_C_API aemc_status aemc_station_applied(const aemc_station* station, aemc_applied* out);
AEMC_C_API aemc_status aemc_station_counters(const aemc_station* station, aemc_counters* out);
/** Seq the next measurement will carry (the first is 1). */
AEMC_C_API aemc_status aemc_station_next_seq(const aemc_station* station, uint64_t* seq);

/** Bytes a measurement payload of ny outputs can take at most (NUL included): a buffer of
 *  this size never gets AEMC_ERR_BUFFER. */
AEMC_C_API size_t aemc_meas_payload_max(size_t ny);

/** A sample taken at host time t_us with outputs y (ny values, finite) on sensor channel
 *  `channel` (0..15): advances to t_us, takes the next seq, stamps it on the plant clock,
 *  echoes the command in force, and writes the protocol v1 "meas" payload (compact JSON) with
 *  a terminating NUL to buf. *len (if not NULL) gets its length without the NUL.
 *  buf_size < aemc_meas_payload_max(ny): AEMC_ERR_BUFFER, *len = that size, nothing taken.
 *  A stamp that would be negative (plant clock before 0): AEMC_ERR_INVALID_ARG. */
AEMC_C_API aemc_status aemc_station_sample(aemc_station* station, int64_t t_us, const double* y,
                                           size_t ny, unsigned channel, char* buf, size_t buf_size,
                                           size_t* len);
/** The same with a raw hardware counter value as the stamp (rotary encoder plants; the server
 *  unwraps it with the plant's configured tick length). */
AEMC_C_API aemc_status aemc_station_sample_ticks(aemc_station* station, int64_t t_us,
                                                 uint32_t ticks, const double* y, size_t ny,
                                                 unsigned channel, char* buf, size_t buf_size,
                                                 size_t* len);

/** The plant clock stepped by delta_us (an NTP step): stamps and apply times follow the new
 *  clock, the commands already buffered keep their real-time meaning. */
AEMC_C_API aemc_status aemc_station_step_clock(aemc_station* station, int64_t delta_us);

#ifdef __cplusplus
}
#endif

#endif /* AEMC_PLANT_C_H */
