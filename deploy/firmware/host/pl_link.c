/* The host's side of the link, compiled: the receive path of the serial acquisition
 * backend (shared/devices/serial_backend.py, docs/hardware.md "Host receive path").
 *
 * At 1 kHz the H-bridge board sends a SENSOR frame of three encoders x 20 sub-samples
 * every millisecond. Decoding it in Python (COBS, CRC, the delta layout) cost about
 * 45 us of the host's tick; this does the same in one call, on the same portable core
 * the firmware uses (pl_unwrap, pl_parse_sensor), so the two sides cannot disagree on
 * the layout. Only a good SENSOR chunk is taken here: every other frame, and every bad
 * chunk, is the Python decoder's, which names the error in words.
 */
#include <string.h>

#include "../core/pl_protocol.h"

/* The header fields, in this order, then the ADC codes and the applied outputs. */
#define PL_LINK_HEAD 11u
#define PL_LINK_FIELDS (PL_LINK_HEAD + PL_MAX_ADCS + PL_MAX_OUTPUTS)

/* Exported for ctypes: declared here, so that -Wmissing-prototypes holds. */
uint32_t pl_link_fields(void);
int pl_link_sensor(const uint8_t *chunk, size_t n, int64_t *fields, int32_t *counts,
                   size_t max_counts);

uint32_t pl_link_fields(void) {
    return PL_LINK_FIELDS;
}

/* One COBS chunk (the bytes between two delimiters) of a SENSOR frame: its fields to
 * fields[PL_LINK_FIELDS] (seq, t_us, cmd_tick, watchdog state, e-stop, switches,
 * encoders, sub-samples, ADC channels, outputs, delta width; then the ADC codes and the
 * applied outputs, unused places 0) and its counts, signed 32-bit as the counters
 * wrap, row after row (encoder e's sample j at counts[e * sub-samples + j]).
 *
 * Returns PL_OK, a PL_ERR_* kind for a chunk that is not a good frame, PL_ERR_ARG for
 * a good frame of another type, or PL_ERR_CAPACITY when max_counts is too small. */
int pl_link_sensor(const uint8_t *chunk, size_t n, int64_t *fields, int32_t *counts,
                   size_t max_counts) {
    uint8_t body[PL_MAX_ENCODED];
    if (n > sizeof body) {
        return PL_ERR_CAPACITY;
    }
    memcpy(body, chunk, n);
    size_t len = 0;
    int kind = pl_unwrap(body, n, &len);
    if (kind != PL_OK) {
        return kind;
    }
    if (body[0] != PL_SENSOR) {
        return PL_ERR_ARG;
    }
    pl_sensor s;
    memset(&s, 0, sizeof s);
    s.counts = counts;
    s.stride = body[16];
    s.max_rows = s.stride > 0u ? (uint16_t)(max_counts / s.stride) : PL_MAX_ENCODERS;
    kind = pl_parse_sensor(body, len, &s);
    if (kind != PL_OK) {
        return kind;
    }
    int64_t head[PL_LINK_HEAD] = {
        s.seq, s.t_us, s.cmd_tick, s.state, s.estop, s.switches,
        s.n_encoders, s.n_sub, s.n_adcs, s.n_outputs, s.delta_bits,
    };
    memcpy(fields, head, sizeof head);
    for (unsigned i = 0; i < PL_MAX_ADCS; i++) {
        fields[PL_LINK_HEAD + i] = i < s.n_adcs ? s.adc[i] : 0;
    }
    for (unsigned i = 0; i < PL_MAX_OUTPUTS; i++) {
        fields[PL_LINK_HEAD + PL_MAX_ADCS + i] = i < s.n_outputs ? s.applied[i] : 0;
    }
    return PL_OK;
}
