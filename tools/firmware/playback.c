/*
 * playback.c: a minimal bare-metal playback of a hopper-fw maneuver library on a Cortex-M4
 * (QEMU's mps2-an386 machine; see README.md beside this file).
 *
 * At liftoff the gait controller knows where the next foot placement is (goal psi) and which
 * body attitude to reach (goal theta): it asks the library for the nearest grid point, then
 * a SysTick interrupt at the library's rate plays that maneuver's setpoints to the two motor
 * drivers, one per tick, from tick 0 (exactly zero) to tick N (exactly zero).
 *
 * The drivers are a stub that records every setpoint; after touchdown the recording is
 * printed through semihosting ("P tick psi l"), so a test can compare it with the library.
 * Build: tools/firmware/build BUILD_DIR OUT.elf  (BUILD_DIR from `hopper-fw library`).
 */
#include "hopper_rt.h"
#include "hop_library.h"

#ifndef GOAL_PSI_URAD
#define GOAL_PSI_URAD (-785398) /* -45 deg: the foot placement for the next touchdown */
#endif
#ifndef GOAL_THETA_URAD
#define GOAL_THETA_URAD 261799 /* 15 deg: the body attitude to reach */
#endif

/* --- the motor driver stub: one setpoint register per axis, every write recorded --- */
static int32_t driver_log[2][HOP_LIBRARY_TICKS_MAX + 1u];
static uint32_t driver_writes[2];

static void driver_write(uint32_t axis, int32_t setpoint)
{
    if (driver_writes[axis] <= HOP_LIBRARY_TICKS_MAX) {
        driver_log[axis][driver_writes[axis]] = setpoint;
    }
    driver_writes[axis]++;
}

/* --- playback ---------------------------------------------------------------------- */
static volatile uint32_t playing;
static volatile uint32_t maneuver;
static volatile uint32_t tick;

/* SysTick: one tick of the maneuver, both axes, then stop after tick N. */
void SysTick_Handler(void)
{
    uint32_t n = hop_library_ticks(maneuver);
    if (!playing) {
        return;
    }
    driver_write(HOP_LIBRARY_AXIS_PSI, hop_library_vel_at(maneuver, HOP_LIBRARY_AXIS_PSI, tick));
    driver_write(HOP_LIBRARY_AXIS_L, hop_library_vel_at(maneuver, HOP_LIBRARY_AXIS_L, tick));
    if (tick == n) {
        playing = 0u;
        HOPPER_SYST_CSR = 0u; /* touchdown: the stance controller takes over */
    }
    tick++;
}

/* Liftoff: pick the maneuver nearest the goal and start the SysTick at the table rate. */
static void liftoff(const int32_t goal_u[HOP_LIBRARY_GRID_AXES])
{
    maneuver = hop_library_index_of(goal_u);
    tick = 0u;
    playing = 1u;
    HOPPER_SYST_RVR = HOPPER_CPU_HZ / HOP_LIBRARY_RATE_HZ - 1u;
    HOPPER_SYST_CVR = 0u;
    HOPPER_SYST_CSR = 7u; /* enabled, interrupt, processor clock */
}

static void print_recording(void)
{
    char line[80];
    uint32_t k;
    char *p = hopper_fmt_str(line, "INDEX ");
    p = hopper_fmt_u64(p, maneuver);
    p = hopper_fmt_str(p, " WRITES ");
    p = hopper_fmt_u64(p, driver_writes[0]);
    (void)hopper_fmt_str(p, "\n");
    hopper_puts(line);
    for (k = 0u; k < driver_writes[0] && k <= HOP_LIBRARY_TICKS_MAX; k++) {
        p = hopper_fmt_str(line, "P ");
        p = hopper_fmt_u64(p, k);
        p = hopper_fmt_str(p, " ");
        p = hopper_fmt_i64(p, driver_log[0][k]);
        p = hopper_fmt_str(p, " ");
        p = hopper_fmt_i64(p, driver_log[1][k]);
        (void)hopper_fmt_str(p, "\n");
        hopper_puts(line);
    }
    hopper_puts("END\n");
}

int main(void)
{
    int32_t goal_u[HOP_LIBRARY_GRID_AXES];
    goal_u[HOP_LIBRARY_GRID_GOAL_PSI] = GOAL_PSI_URAD;
    goal_u[HOP_LIBRARY_GRID_GOAL_THETA] = GOAL_THETA_URAD;
    liftoff(goal_u);
    while (playing) {
        __asm__ volatile("wfi");
    }
    print_recording();
    return 0;
}
