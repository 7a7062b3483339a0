/* Bare-metal runtime for QEMU mps2-an386 (Cortex-M4), used by hopper-fw verify and by the
 * firmware example: vector table, reset handler (.data copied, .bss zeroed), semihosting
 * output and exit, and decimal text helpers.  No C library; link with -lgcc. */
#include "hopper_rt.h"

extern uint32_t __bss_start, __bss_end, __data_start, __data_end, __data_load, __stack_top;
int main(void);
void hopper_reset(void);
void hopper_fault(void);
void SysTick_Handler(void) __attribute__((weak, alias("hopper_fault")));

__attribute__((section(".vectors"), used)) static const uintptr_t hopper_vectors[16] = {
    (uintptr_t)&__stack_top, (uintptr_t)hopper_reset, (uintptr_t)hopper_fault,
    (uintptr_t)hopper_fault, (uintptr_t)hopper_fault, (uintptr_t)hopper_fault,
    (uintptr_t)hopper_fault, 0u, 0u, 0u, 0u, (uintptr_t)hopper_fault, (uintptr_t)hopper_fault,
    0u, (uintptr_t)hopper_fault, (uintptr_t)SysTick_Handler,
};

static int hopper_semihost(int op, const void *arg)
{
    register int r0 __asm__("r0") = op;
    register const void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

void hopper_puts(const char *s)
{
    (void)hopper_semihost(0x04, s);
}

void hopper_exit(int code)
{
    /* ADP_Stopped_ApplicationExit: QEMU exits 0; RunTimeErrorUnknown: it exits 1 */
    (void)hopper_semihost(0x18, (const void *)(uintptr_t)(code == 0 ? 0x20026u : 0x20023u));
    for (;;) {
    }
}

void hopper_fault(void)
{
    hopper_puts("FAULT\n");
    hopper_exit(1);
}

void hopper_reset(void)
{
    uint32_t *src = &__data_load;
    uint32_t *dst;
    /* CP10 and CP11 (the FPU) full access, for code built with -mfloat-abi=hard */
    *(volatile uint32_t *)0xE000ED88u |= 0xFu << 20;
    __asm__ volatile("dsb\n\tisb" ::: "memory");
    for (dst = &__data_start; dst < &__data_end; dst++) {
        *dst = *src++;
    }
    for (dst = &__bss_start; dst < &__bss_end; dst++) {
        *dst = 0u;
    }
    hopper_exit(main());
}

char *hopper_fmt_u64(char *out, uint64_t v)
{
    char tmp[24];
    int n = 0;
    do {
        tmp[n++] = (char)('0' + (int)(v % 10u));
        v /= 10u;
    } while (v != 0u);
    while (n > 0) {
        *out++ = tmp[--n];
    }
    *out = 0;
    return out;
}

char *hopper_fmt_i64(char *out, int64_t v)
{
    if (v < 0) {
        *out++ = '-';
        return hopper_fmt_u64(out, (uint64_t)0 - (uint64_t)v);
    }
    return hopper_fmt_u64(out, (uint64_t)v);
}

char *hopper_fmt_str(char *out, const char *s)
{
    while (*s) {
        *out++ = *s++;
    }
    *out = 0;
    return out;
}
