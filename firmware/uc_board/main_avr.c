/* uC board entry point on the ATmega1284P. */
#include "../hal/hal.h"
#include "uc_app.h"

int main(void)
{
    uc_app_init();
    for (;;) {
        uc_app_poll();
        hal_idle(); /* until the next interrupt: a byte, the tick, the ADC */
    }
}
