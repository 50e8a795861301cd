/* twip_loop.h - when a port's main loop runs the next control period.
 *
 * realtime: every twip_fw_period_us() of the port's clock. lockstep (spec section 14, item 12): device time
 * is virtual. The host's first Command starts the clock; then it advances one period per Command answering
 * the latest Telemetry (echoing its sequence number), or when no such Command came for silence_us of the
 * port's clock (a lost frame costs one period, never a deadlock), so a run does not depend on how fast the
 * machine is. */
#ifndef TWIP_LOOP_H
#define TWIP_LOOP_H

#include <stdint.h>

#include "twip_fw.h"

/* lockstep: the spec's wait for an answering Command before the clock advances anyway */
#define TWIP_LOOP_LOCKSTEP_SILENCE_US 5000u

typedef struct {
    int lockstep;
    uint32_t virtual_us;      /* device time in lockstep */
    uint32_t next_step_us;    /* realtime: port clock of the next period */
    uint32_t wait_started_us; /* lockstep: port clock when the current period began */
    uint32_t answers_at_step; /* lockstep: fw->answers_received when the current period began */
    uint8_t started;          /* lockstep: a Command has arrived (the clock runs) */
    uint32_t silence_us;      /* lockstep: advance anyway after this long without an answering Command */
} twip_loop_t;

void twip_loop_init(twip_loop_t *loop, int lockstep, uint32_t silence_us, uint32_t now_us);
/* 1 if a control period is due at port clock now_us (in lockstep, the virtual time has advanced). */
int twip_loop_due(twip_loop_t *loop, const twip_fw_t *fw, uint32_t now_us);
/* After a software reset (the clock keeps running). */
void twip_loop_restart(twip_loop_t *loop, const twip_fw_t *fw);

#endif
