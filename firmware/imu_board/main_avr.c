/* IMU board entry point on the ATmega1284P. */
#include "../hal/hal.h"
#include "imu_app.h"

int main(void)
{
    imu_app_init();
    for (;;) {
        imu_app_poll();
        hal_idle(); /* until the next interrupt: a byte, the tick, the ADC */
    }
}
