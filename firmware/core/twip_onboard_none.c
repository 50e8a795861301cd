/* A build without an emitted design: no on-board controller, ONBOARD is refused. */
#include "twip_onboard.h"

#include <string.h>

void twip_onboard_attach(twip_fw_t *fw, twip_onboard_state_t *state)
{
    (void)state;
    memset(&fw->onboard, 0, sizeof fw->onboard);
}
