/* aemc_mcu_codec: protocol v1 `cmd` decoder and `meas` encoder for aemc_mcu, C99, no heap.
 *
 * The decoder applies the protocol's rules (docs/protocol.md, "Common rules" and "cmd"; the
 * same verdicts and reasons as the C++ codec, tests/mcu checks them on the shared schema
 * examples) and writes the fields the core needs into an aemc_mcu_cmd. It works in place on the
 * payload (two passes, no token array), with recursion depth bounded by the JSON nesting limit.
 *
 * Numbers: integers are exact; other numbers are converted with at most a few units in the last
 * place of error (exact for up to 15 significant digits and decimal exponents within +-22; the
 * tests say how close the rest is), and the limit of double (1.7976931348623157e308) is decided
 * exactly. With AEMC_MCU_REAL = float a finite number beyond float's range is out_of_range.
 *
 * The encoder writes meas compactly with sorted keys; doubles with 17 significant digits (not the
 * shortest form the C++ encoder writes; both decoders accept either). */
#ifndef AEMC_MCU_CODEC_H
#define AEMC_MCU_CODEC_H

#include <stddef.h>
#include <stdint.h>

#include "aemc_mcu.h"

#ifdef __cplusplus
extern "C" {
#endif

#define AEMC_MCU_MAX_PAYLOAD 4096 /* protocol: longer payloads are refused before parsing */
#ifndef AEMC_MCU_JSON_MAX_DEPTH
#define AEMC_MCU_JSON_MAX_DEPTH 64 /* protocol: deeper nesting is malformed_json */
#endif

/* The protocol's rejection reasons (docs/protocol.md, "Rejection reasons"), in its order. */
typedef enum aemc_mcu_reject {
  AEMC_MCU_DECODED = 0,
  AEMC_MCU_TOO_LARGE,
  AEMC_MCU_MALFORMED_JSON,
  AEMC_MCU_NOT_OBJECT,
  AEMC_MCU_WRONG_VERSION,
  AEMC_MCU_MISSING_FIELD,
  AEMC_MCU_UNKNOWN_FIELD,
  AEMC_MCU_WRONG_TYPE,
  AEMC_MCU_NON_FINITE,
  AEMC_MCU_OUT_OF_RANGE,
  AEMC_MCU_WRONG_SIZE
} aemc_mcu_reject;

/* "too_large", "malformed_json", ... (the C++ codec's names, the daemon's counter names). */
const char* aemc_mcu_reject_name(aemc_mcu_reject r);

typedef struct aemc_mcu_decode_error {
  aemc_mcu_reject reason;
  /* JSON path of the field at fault ("seq", "horizon.u[2]"), empty for the payload as a whole;
   * printable ASCII, other bytes of a key written \\xNN as the C++ codec does, cut to fit. */
  char field[48];
} aemc_mcu_decode_error;

/* Decodes a cmd payload for a plant with config->nu inputs and horizons of at most
 * config->max_horizon entries (at most AEMC_MCU_MAX_HORIZON are kept). Returns AEMC_MCU_DECODED
 * and fills *out, or the reason (also in *err if err is not NULL); *out is then unspecified. A
 * config nu outside [1, AEMC_MCU_MAX_NU] refuses every payload (wrong_size at u). */
aemc_mcu_reject aemc_mcu_decode_cmd(const char* payload, size_t len, const aemc_mcu_config* config,
                                    aemc_mcu_cmd* out, aemc_mcu_decode_error* err);

/* Writes the meas of a sample: header from aemc_mcu_sample(), ny finite outputs y, channel ch
 * (0..15, 0 is left out). Returns the length written (a terminating NUL follows), 0 if it does
 * not fit in cap bytes, y has a non-finite value or ch > 15. ny doubles need at most 25 bytes
 * each, the rest at most 100. */
size_t aemc_mcu_encode_meas(const aemc_mcu_meas_header* h, const double* y, size_t ny, unsigned ch,
                            char* buf, size_t cap);

#ifdef __cplusplus
}
#endif

#endif /* AEMC_MCU_CODEC_H */
