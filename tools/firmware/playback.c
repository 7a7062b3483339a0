/*
 * playback.c: a minimal bare-metal playback of a hopper-fw maneuver library on a Cortex-M4
 * (QEMU's mps2-an386 machine; see README.md beside this file).
 *
 * At liftoff the gait controller knows where the next foot placement is (goal psi) and which
 * body attitude to reach (goal theta): it asks the library for the nearest grid point, then
 * a SysTick interrupt at the library's rate plays that maneuver's setpoints to the two motor
 * drivers, one per tick, from tick 0 (exactly zero) to tick N (exactly zero).
 *
 * With the library's re-plan (a build with firmware.replan: true; tools/firmware/build
 * defines HOPPER_REPLAN), it re-plans instead for the state it measured at liftoff (leg angle,
 * extension, body angle; LIFTOFF_* below) and the flight time (FLIGHT_TICKS), to the goal
 * state (GOAL_PSI, GOAL_L, GOAL_THETA); where the re-plan's status is not 0 (not converged, or
 * a limit its test cannot guarantee) it plays the library's blend at the same displacement
 * (the example library's maneuvers start at 0, so the grid's goal is the displacement).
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

#ifdef HOPPER_REPLAN
#include "hop_library_replan.h"
#ifndef LIFTOFF_PSI
#define LIFTOFF_PSI 0.02f /* rad, measured at liftoff */
#endif
#ifndef LIFTOFF_L
#define LIFTOFF_L 0.03f /* m */
#endif
#ifndef LIFTOFF_THETA
#define LIFTOFF_THETA (-0.05f) /* rad */
#endif
#ifndef FLIGHT_TICKS
#define FLIGHT_TICKS 4600u /* the flight time from the hop's height, in whole ticks */
#endif
#ifndef GOAL_PSI
#define GOAL_PSI (-0.6f) /* rad: the foot placement */
#endif
#ifndef GOAL_L
#define GOAL_L 0.25f /* m */
#endif
#ifndef GOAL_THETA
#define GOAL_THETA 0.25f /* rad: the body attitude */
#endif
#define PLAY_MAX (FLIGHT_TICKS > HOP_LIBRARY_TICKS_MAX ? FLIGHT_TICKS : HOP_LIBRARY_TICKS_MAX)
#else
#define PLAY_MAX HOP_LIBRARY_TICKS_MAX
#endif

/* --- the motor driver stub: one setpoint register per axis, every write recorded --- */
static int32_t driver_log[2][PLAY_MAX + 1u];
static uint32_t driver_writes[2];

static void driver_write(uint32_t axis, int32_t setpoint)
{
    if (driver_writes[axis] <= PLAY_MAX) {
        driver_log[axis][driver_writes[axis]] = setpoint;
    }
    driver_writes[axis]++;
}

/* --- playback ---------------------------------------------------------------------- */
static volatile uint32_t playing;
static volatile uint32_t maneuver;
static volatile uint32_t tick;

#ifdef HOPPER_REPLAN
static hop_library_plan_t plan;
static hop_library_blend_t blend;
static volatile uint32_t mode; /* 0 the re-plan, 1 the blend */
static uint32_t status;
#endif

/* SysTick: one tick of the maneuver, both axes, then stop after tick N. */
void SysTick_Handler(void)
{
#ifdef HOPPER_REPLAN
    uint32_t n = mode == 0u ? plan.ticks : HOP_LIBRARY_TICKS;
    if (!playing) {
        return;
    }
    if (mode == 0u) {
        driver_write(HOP_LIBRARY_AXIS_PSI, hop_library_plan_vel_at(&plan, 0u, tick));
        driver_write(HOP_LIBRARY_AXIS_L, hop_library_plan_vel_at(&plan, 1u, tick));
    } else {
        driver_write(HOP_LIBRARY_AXIS_PSI, hop_library_blend_vel_at(&blend, 0u, tick));
        driver_write(HOP_LIBRARY_AXIS_L, hop_library_blend_vel_at(&blend, 1u, tick));
    }
#else
    uint32_t n = hop_library_ticks(maneuver);
    if (!playing) {
        return;
    }
    driver_write(HOP_LIBRARY_AXIS_PSI, hop_library_vel_at(maneuver, HOP_LIBRARY_AXIS_PSI, tick));
    driver_write(HOP_LIBRARY_AXIS_L, hop_library_vel_at(maneuver, HOP_LIBRARY_AXIS_L, tick));
#endif
    if (tick == n) {
        playing = 0u;
        HOPPER_SYST_CSR = 0u; /* touchdown: the stance controller takes over */
    }
    tick++;
}

/* Liftoff: pick the maneuver nearest the goal (with the re-plan: re-plan for the measured
 * state, or blend where its status says so) and start the SysTick at the table rate. */
static void liftoff(const int32_t goal_u[HOP_LIBRARY_GRID_AXES])
{
#ifdef HOPPER_REPLAN
    static const float measured[3] = {LIFTOFF_PSI, LIFTOFF_L, LIFTOFF_THETA};
    static const float goal[3] = {GOAL_PSI, GOAL_L, GOAL_THETA};
    status = hop_library_replan(measured, FLIGHT_TICKS, goal, &plan);
    mode = status == 0u ? 0u : 1u;
    if (mode == 1u) {
        (void)hop_library_blend(goal_u, &blend);
    }
#else
    maneuver = hop_library_index_of(goal_u);
#endif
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
    char *p;
#ifdef HOPPER_REPLAN
    p = hopper_fmt_str(line, mode == 0u ? "REPLAN STATUS " : "BLEND STATUS ");
    p = hopper_fmt_u64(p, status);
    p = hopper_fmt_str(p, " ITERATIONS ");
    p = hopper_fmt_u64(p, plan.iterations);
    (void)hopper_fmt_str(p, "\n");
    hopper_puts(line);
#endif
    p = hopper_fmt_str(line, "INDEX ");
    p = hopper_fmt_u64(p, maneuver);
    p = hopper_fmt_str(p, " WRITES ");
    p = hopper_fmt_u64(p, driver_writes[0]);
    (void)hopper_fmt_str(p, "\n");
    hopper_puts(line);
    for (k = 0u; k < driver_writes[0] && k <= PLAY_MAX; k++) {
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
#ifdef HOPPER_REPLAN /* the blend's goal: the displacement (the library starts at 0) */
    goal_u[HOP_LIBRARY_GRID_GOAL_PSI] = (int32_t)((GOAL_PSI - LIFTOFF_PSI) * 1.0e6f);
    goal_u[HOP_LIBRARY_GRID_GOAL_THETA] = (int32_t)((GOAL_THETA - LIFTOFF_THETA) * 1.0e6f);
#else
    goal_u[HOP_LIBRARY_GRID_GOAL_PSI] = GOAL_PSI_URAD;
    goal_u[HOP_LIBRARY_GRID_GOAL_THETA] = GOAL_THETA_URAD;
#endif
    liftoff(goal_u);
    while (playing) {
        __asm__ volatile("wfi");
    }
    print_recording();
    return 0;
}
