/* twip_onboard.h - ONBOARD mode: the design emitted by `twiplab design --emit-c DIR` behind twip_onboard_t.
 *
 * Build with the design (make DESIGN=DIR): twip_onboard_design.c runs DIR's estimator and controller and
 * the motor map. Without one (twip_onboard_none.c) the board refuses ONBOARD with Event ARM_REFUSED. */
#ifndef TWIP_ONBOARD_H
#define TWIP_ONBOARD_H

#include "twip_fw.h"

#ifdef TWIP_HAVE_DESIGN
#include "twip_design.h"
typedef struct {
    twip_design_t design;
} twip_onboard_state_t;
#else
typedef struct {
    uint8_t unused;
} twip_onboard_state_t;
#endif

/* Install the on-board controller (if this build has one) into fw; call before twip_fw_init. */
void twip_onboard_attach(twip_fw_t *fw, twip_onboard_state_t *state);

#endif
