/* tools/rig/uml-fxsave.c: starts a program with ptrace(PTRACE_GETREGSET, pid, NT_X86_XSTATE, ...) failing
 * with EIO, so that User-Mode Linux falls back to the classic FXSAVE ptrace
 * calls.  UML 6.1 sizes its XSAVE buffer for CPUs without AMX; on larger
 * XSAVE areas the host refuses its PTRACE_SETREGSET (EFAULT) and UML panics.
 *
 * It also holds the host's /dev/cpu_dma_latency at 0 us for the program's
 * lifetime when it may (root): the rig's timers are the host's, and on a
 * virtual machine a vCPU that halts between ticks wakes tens of microseconds
 * late (cyclictest makes the same request).  HOPPER_RIG_PM_QOS=0 skips it.
 *
 * And it pins itself (so UML and every process UML starts) to one host CPU,
 * the last one it may use, or HOPPER_RIG_CPU (a number, or "all" to leave
 * the affinity alone): UML's kernel and its guest processes hand the CPU to
 * each other through ptrace at every system call, and on one CPU that is a
 * plain context switch where across CPUs it is a cross-CPU wake-up, which on
 * a virtual machine costs an exit; measured here, pinning halves the cost of
 * a system call in the rig and cuts the wake-up jitter of its timers. */
#define _GNU_SOURCE
#include <errno.h>
#include <sched.h>
#include <fcntl.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <linux/audit.h>
#include <linux/filter.h>
#include <linux/seccomp.h>
#include <stddef.h>
#include <stdio.h>
#include <sys/prctl.h>
#include <sys/ptrace.h>
#include <sys/syscall.h>
#include <unistd.h>

#ifndef NT_X86_XSTATE
#define NT_X86_XSTATE 0x202
#endif

int main(int argc, char **argv)
{
    struct sock_filter filter[] = {
        BPF_STMT(BPF_LD | BPF_W | BPF_ABS, offsetof(struct seccomp_data, arch)),
        BPF_JUMP(BPF_JMP | BPF_JEQ | BPF_K, AUDIT_ARCH_X86_64, 1, 0),
        BPF_STMT(BPF_RET | BPF_K, SECCOMP_RET_ALLOW),
        BPF_STMT(BPF_LD | BPF_W | BPF_ABS, offsetof(struct seccomp_data, nr)),
        BPF_JUMP(BPF_JMP | BPF_JEQ | BPF_K, __NR_ptrace, 1, 0),
        BPF_STMT(BPF_RET | BPF_K, SECCOMP_RET_ALLOW),
        BPF_STMT(BPF_LD | BPF_W | BPF_ABS, offsetof(struct seccomp_data, args[0])),
        BPF_JUMP(BPF_JMP | BPF_JEQ | BPF_K, PTRACE_GETREGSET, 1, 0),
        BPF_STMT(BPF_RET | BPF_K, SECCOMP_RET_ALLOW),
        BPF_STMT(BPF_LD | BPF_W | BPF_ABS, offsetof(struct seccomp_data, args[2])),
        BPF_JUMP(BPF_JMP | BPF_JEQ | BPF_K, NT_X86_XSTATE, 1, 0),
        BPF_STMT(BPF_RET | BPF_K, SECCOMP_RET_ALLOW),
        BPF_STMT(BPF_RET | BPF_K, SECCOMP_RET_ERRNO | (EIO & SECCOMP_RET_DATA)),
    };
    struct sock_fprog prog = {(unsigned short)(sizeof(filter) / sizeof(filter[0])), filter};
    if (argc < 2) {
        fprintf(stderr, "usage: %s PROGRAM [ARGS...]\n", argv[0]);
        return 2;
    }
    if (prctl(PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0) != 0 ||
        prctl(PR_SET_SECCOMP, SECCOMP_MODE_FILTER, &prog) != 0) {
        perror("seccomp");
        return 125;
    }
    const char *pin = getenv("HOPPER_RIG_CPU");
    if (!pin || strcmp(pin, "all") != 0) {
        cpu_set_t set;
        int cpu = -1;
        if (pin && *pin) {
            char *end;
            long want = strtol(pin, &end, 10);
            if (*end != '\0' || want < 0 || want >= CPU_SETSIZE) {
                fprintf(stderr, "HOPPER_RIG_CPU: expected a CPU number or 'all', got '%s'\n", pin);
                return 125;
            }
            cpu = (int)want;
        } else if (sched_getaffinity(0, sizeof set, &set) == 0) {
            for (int i = 0; i < CPU_SETSIZE; i++) {
                if (CPU_ISSET(i, &set)) {
                    cpu = i;
                }
            }
        }
        if (cpu >= 0) {
            CPU_ZERO(&set);
            CPU_SET(cpu, &set);
            if (sched_setaffinity(0, sizeof set, &set) != 0) {
                perror("sched_setaffinity");
                return 125;
            }
        }
    }
    const char *qos = getenv("HOPPER_RIG_PM_QOS");
    if (!qos || strcmp(qos, "0") != 0) {
        int fd = open("/dev/cpu_dma_latency", O_WRONLY);  /* kept open across exec */
        int32_t zero = 0;
        if (fd >= 0 && write(fd, &zero, sizeof zero) != (ssize_t)sizeof zero) {
            close(fd);
        }
    }
    execv(argv[1], argv + 1);
    perror("execv");
    return 127;
}
