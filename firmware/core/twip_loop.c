/* twip_loop.c - control-period scheduling for the ports (see twip_loop.h). */
#include "twip_loop.h"

#define RESYNC_AFTER_US 100000u

void twip_loop_init(twip_loop_t *loop, int lockstep, uint32_t silence_us, uint32_t now_us)
{
    loop->silence_us = silence_us;
    loop->lockstep = lockstep;
    loop->virtual_us = 0u;
    loop->next_step_us = now_us;
    loop->wait_started_us = now_us;
    loop->answers_at_step = 0u;
    loop->started = 0u;
}

void twip_loop_restart(twip_loop_t *loop, const twip_fw_t *fw)
{
    loop->answers_at_step = fw->answers_received;
}

int twip_loop_due(twip_loop_t *loop, const twip_fw_t *fw, uint32_t now_us)
{
    uint32_t period = twip_fw_period_us(fw);
    if (loop->lockstep) {
        if (!loop->started) {
            if (fw->commands_received == 0u) {
                return 0; /* the host's first Command starts the clock */
            }
            loop->started = 1u;
            loop->wait_started_us = now_us;
        }
        if (fw->answers_received != loop->answers_at_step || now_us - loop->wait_started_us >= loop->silence_us) {
            loop->answers_at_step = fw->answers_received;
            loop->wait_started_us = now_us;
            loop->virtual_us += period;
            return 1;
        }
        return 0;
    }
    if ((int32_t)(now_us - loop->next_step_us) >= 0) {
        loop->next_step_us += period;
        if ((int32_t)(now_us - loop->next_step_us) > (int32_t)RESYNC_AFTER_US) {
            loop->next_step_us = now_us + period; /* fell far behind (suspended?): resynchronise */
        }
        return 1;
    }
    return 0;
}
