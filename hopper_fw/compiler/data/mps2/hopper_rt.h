/* Bare-metal runtime for QEMU mps2-an386 (Cortex-M4): semihosting output and exit,
 * SysTick, and small text helpers.  No C library. */
#ifndef HOPPER_RT_H
#define HOPPER_RT_H
#include <stdint.h>

#define HOPPER_SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define HOPPER_SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define HOPPER_SYST_CVR (*(volatile uint32_t *)0xE000E018u)
#define HOPPER_CPU_HZ 25000000u /* mps2-an386 SYSCLK */

void hopper_puts(const char *s);            /* semihosting SYS_WRITE0 */
void hopper_exit(int code);                 /* semihosting SYS_EXIT: QEMU exits 0 or 1 */
char *hopper_fmt_i64(char *out, int64_t v); /* decimal; returns the end (NUL written) */
char *hopper_fmt_u64(char *out, uint64_t v);
char *hopper_fmt_str(char *out, const char *s);
#endif
