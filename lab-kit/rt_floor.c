/*
 * rt_floor: what a machine's scheduler and loopback network allow a paced RTHS loop, in C.
 *
 * Measures, at one sample rate (default 4096 Hz), with CPU-bound hogs running (forked here,
 * ordinary priority, on every core):
 *
 *   sleep      wake-up lateness of clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME) on the
 *              absolute deadlines t0 + k/fs, one SCHED_FIFO thread on --cpu-host
 *   sleepspin  the same, sleeping until --spin-us before each deadline, then busy-waiting
 *   pingpong   the UDP exchange of the rths protocol's sizes on loopback between two
 *              SCHED_FIFO threads on two cores: the "controller" (--cpu-ctrl) ticks with
 *              sleep+spin, sends a SAMPLE-sized datagram stamped with its tick time, then
 *              waits up to a quarter period for the COMMAND answering the previous sample;
 *              the "host" (--cpu-host) blocks in recv, and answers at once. Reported: the
 *              host's lateness (receipt - controller's tick; the rths paced clock's
 *              "lateness"; later than one period is an overrun), the controller's own tick
 *              lateness, and commands missed (not in by the next tick plus a quarter
 *              period, as rths lab-server's command_grace).
 *   pingpong-poll  as pingpong, the host busy-polling a non-blocking socket instead of
 *              blocking (it sleeps until --spin-us before the next sample is due)
 *
 * Build and run (root, or CAP_SYS_NICE, for SCHED_FIFO):
 *   cc -std=c99 -O2 -Wall -Wextra -o rt_floor rt_floor.c -lpthread -lm
 *   ./rt_floor --seconds 30 --fs 4096 --hogs 2 [--mode all]
 * It changes no system setting; it prints sched_rt_runtime_us so the reader knows whether
 * real-time throttling was on.
 */
#define _GNU_SOURCE
#include <arpa/inet.h>
#include <errno.h>
#include <netinet/in.h>
#include <poll.h>
#include <pthread.h>
#include <sched.h>
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/socket.h>
#include <sys/types.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#define SAMPLE_BYTES (48 + 8 * (6 + 6 + 6 + 8)) /* header + LVDTs, forces, pose, counters */
#define COMMAND_BYTES (48 + 8 * 7)              /* header + 6 commands and the stage drive */

static double g_fs = 4096.0, g_seconds = 20.0, g_spin_us = 150.0;
static int g_cpu_host = 1, g_cpu_ctrl = 0, g_prio = 80;

static int64_t now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (int64_t)t.tv_sec * 1000000000LL + t.tv_nsec;
}

static void sleep_abs(int64_t t) {
    struct timespec ts = {(time_t)(t / 1000000000LL), (long)(t % 1000000000LL)};
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) == EINTR) {
    }
}

static int64_t wait_until(int64_t deadline, int64_t spin) {
    int64_t t = now_ns();
    if (spin >= 0 && deadline - t > spin) sleep_abs(deadline - spin);
    while ((t = now_ns()) < deadline) {
    }
    return t;
}

static int make_rt(int cpu, const char *who) {
    cpu_set_t set;
    CPU_ZERO(&set);
    CPU_SET(cpu, &set);
    if (pthread_setaffinity_np(pthread_self(), sizeof set, &set) != 0) {
        fprintf(stderr, "%s: cannot pin to core %d\n", who, cpu);
        return -1;
    }
    struct sched_param p = {.sched_priority = g_prio};
    int rc = pthread_setschedparam(pthread_self(), SCHED_FIFO, &p);
    if (rc != 0) {
        fprintf(stderr, "%s: SCHED_FIFO refused (%s)\n", who, strerror(rc));
        return -1;
    }
    return 0;
}

static int cmp_f(const void *a, const void *b) {
    float x = *(const float *)a, y = *(const float *)b;
    return (x > y) - (x < y);
}

static void report(const char *what, float *v, long n, double period_us) {
    if (n <= 0) {
        printf("  %-26s no samples\n", what);
        return;
    }
    long over = 0;
    for (long i = 0; i < n; i++) over += v[i] > period_us;
    qsort(v, (size_t)n, sizeof *v, cmp_f);
#define Q(p) v[(long)((p) * (double)(n - 1))]
    printf("  %-26s n %8ld  p50 %7.1f  p99 %7.1f  p99.9 %7.1f  max %8.1f us  > period %ld "
           "(%.4f %%)\n",
           what, n, Q(0.5), Q(0.99), Q(0.999), v[n - 1], over, 100.0 * over / n);
#undef Q
}

/* -- sleep / sleepspin ------------------------------------------------------------------ */
struct tick_args {
    int64_t spin;
    float *late;
    long n;
};

static void *tick_thread(void *arg) {
    struct tick_args *a = arg;
    if (make_rt(g_cpu_host, "clock") != 0) {
        a->n = -1;
        return NULL;
    }
    double dt = 1e9 / g_fs;
    int64_t t0 = now_ns() + 1000000;
    for (long k = 0; k < a->n; k++) {
        int64_t d = t0 + (int64_t)(k * dt);
        int64_t t = a->spin < 0 ? (sleep_abs(d), now_ns()) : wait_until(d, a->spin);
        a->late[k] = (float)((t - d) / 1e3);
    }
    return NULL;
}

static void run_ticks(const char *name, int64_t spin) {
    struct tick_args a = {spin, NULL, (long)(g_seconds * g_fs)};
    a.late = calloc((size_t)a.n, sizeof(float));
    pthread_t th;
    pthread_create(&th, NULL, tick_thread, &a);
    pthread_join(th, NULL);
    printf("%s:\n", name);
    report("wake-up lateness", a.late, a.n, 1e6 / g_fs);
    free(a.late);
}

/* -- pingpong --------------------------------------------------------------------------- */
struct pp {
    int s_ctrl, s_host;
    struct sockaddr_in a_ctrl, a_host;
    long n;
    int host_polls;
    volatile int done;
    float *host_late, *ctrl_late;
    long n_host, missed, late_cmd;
};

static void put_i64(unsigned char *b, int64_t v) { memcpy(b, &v, 8); } /* little-endian host */
static int64_t get_i64(const unsigned char *b) {
    int64_t v;
    memcpy(&v, b, 8);
    return v;
}

static void *ctrl_thread(void *arg) {
    struct pp *p = arg;
    if (make_rt(g_cpu_ctrl, "controller") != 0) {
        p->done = -1;
        return NULL;
    }
    unsigned char sb[SAMPLE_BYTES] = {0}, rb[2048];
    double dt = 1e9 / g_fs;
    int64_t spin = (int64_t)(g_spin_us * 1e3), grace = (int64_t)(0.25 * dt);
    int64_t t0 = now_ns() + 20000000;
    long have_upto = -1;
    for (long k = 0; k < p->n; k++) {
        int64_t d = t0 + (int64_t)(k * dt);
        int64_t t = wait_until(d, spin);
        p->ctrl_late[k] = (float)((t - d) / 1e3);
        /* the command answering sample k-1: up to a quarter period after the tick */
        while (k > 0 && have_upto < k - 1) {
            int64_t left = t + grace - now_ns();
            struct pollfd pf = {p->s_ctrl, POLLIN, 0};
            if (left <= 0 || poll(&pf, 1, 0) <= 0) {
                if (left <= 0) break;
                continue; /* spin-poll within the grace */
            }
            ssize_t r = recv(p->s_ctrl, rb, sizeof rb, 0);
            if (r == COMMAND_BYTES) {
                long s = (long)get_i64(rb + 16);
                if (s > have_upto) have_upto = s;
            }
        }
        if (k > 0 && have_upto < k - 1) p->missed++;
        /* drain late ones (counted, not used) */
        for (;;) {
            ssize_t r = recv(p->s_ctrl, rb, sizeof rb, MSG_DONTWAIT);
            if (r < 0) break;
            if (r == COMMAND_BYTES) {
                long s = (long)get_i64(rb + 16);
                if (s > have_upto) {
                    have_upto = s;
                    p->late_cmd++;
                }
            }
        }
        put_i64(sb + 16, k);
        put_i64(sb + 32, t);
        sendto(p->s_ctrl, sb, sizeof sb, 0, (struct sockaddr *)&p->a_host, sizeof p->a_host);
    }
    p->done = 1;
    return NULL;
}

static void *host_thread(void *arg) {
    struct pp *p = arg;
    if (make_rt(g_cpu_host, "host") != 0) {
        p->done = -1;
        return NULL;
    }
    unsigned char rb[2048], cb[COMMAND_BYTES] = {0};
    double dt = 1e9 / g_fs;
    int64_t spin = (int64_t)(g_spin_us * 1e3), next_due = 0;
    while (!p->done) {
        ssize_t r;
        if (p->host_polls) {
            if (next_due) wait_until(next_due, spin);
            int64_t give_up = now_ns() + 100000000;
            while ((r = recv(p->s_host, rb, sizeof rb, MSG_DONTWAIT)) < 0 && now_ns() < give_up &&
                   !p->done) {
            }
        } else {
            struct pollfd pf = {p->s_host, POLLIN, 0};
            if (poll(&pf, 1, 100) <= 0) continue;
            r = recv(p->s_host, rb, sizeof rb, 0);
        }
        if (r != SAMPLE_BYTES) continue;
        int64_t t = now_ns(), tick = get_i64(rb + 32);
        p->host_late[p->n_host++] = (float)((t - tick) / 1e3);
        next_due = tick + (int64_t)dt;
        memcpy(cb + 16, rb + 16, 8);
        put_i64(cb + 32, tick);
        sendto(p->s_host, cb, sizeof cb, 0, (struct sockaddr *)&p->a_ctrl, sizeof p->a_ctrl);
    }
    return NULL;
}

static int udp_socket(struct sockaddr_in *a) {
    int s = socket(AF_INET, SOCK_DGRAM, 0);
    memset(a, 0, sizeof *a);
    a->sin_family = AF_INET;
    a->sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    bind(s, (struct sockaddr *)a, sizeof *a);
    socklen_t len = sizeof *a;
    getsockname(s, (struct sockaddr *)a, &len);
    return s;
}

static void run_pingpong(const char *name, int host_polls) {
    struct pp p;
    memset(&p, 0, sizeof p);
    p.n = (long)(g_seconds * g_fs);
    p.host_polls = host_polls;
    p.s_ctrl = udp_socket(&p.a_ctrl);
    p.s_host = udp_socket(&p.a_host);
    p.host_late = calloc((size_t)p.n + 16, sizeof(float));
    p.ctrl_late = calloc((size_t)p.n, sizeof(float));
    pthread_t th, tc;
    pthread_create(&th, NULL, host_thread, &p);
    pthread_create(&tc, NULL, ctrl_thread, &p);
    pthread_join(tc, NULL);
    p.done = 1;
    pthread_join(th, NULL);
    double period = 1e6 / g_fs;
    printf("%s:\n", name);
    report("controller tick lateness", p.ctrl_late, p.n, period);
    report("host lateness (rths's)", p.host_late, p.n_host, period);
    printf("  commands missed %ld of %ld (%.4f %%), late %ld\n", p.missed, p.n,
           100.0 * p.missed / p.n, p.late_cmd);
    close(p.s_ctrl);
    close(p.s_host);
    free(p.host_late);
    free(p.ctrl_late);
}

int main(int argc, char **argv) {
    const char *mode = "all";
    int hogs = 2;
    for (int i = 1; i + 1 < argc; i += 2) {
        if (!strcmp(argv[i], "--fs")) g_fs = atof(argv[i + 1]);
        else if (!strcmp(argv[i], "--seconds")) g_seconds = atof(argv[i + 1]);
        else if (!strcmp(argv[i], "--spin-us")) g_spin_us = atof(argv[i + 1]);
        else if (!strcmp(argv[i], "--hogs")) hogs = atoi(argv[i + 1]);
        else if (!strcmp(argv[i], "--cpu-host")) g_cpu_host = atoi(argv[i + 1]);
        else if (!strcmp(argv[i], "--cpu-ctrl")) g_cpu_ctrl = atoi(argv[i + 1]);
        else if (!strcmp(argv[i], "--prio")) g_prio = atoi(argv[i + 1]);
        else if (!strcmp(argv[i], "--mode")) mode = argv[i + 1];
        else {
            fprintf(stderr, "unknown option %s\n", argv[i]);
            return 2;
        }
    }
    if (mlockall(MCL_CURRENT | MCL_FUTURE) != 0) fprintf(stderr, "mlockall refused\n");
    FILE *f = fopen("/proc/sys/kernel/sched_rt_runtime_us", "r");
    long rt = 0;
    if (f) {
        if (fscanf(f, "%ld", &rt) != 1) rt = 0;
        fclose(f);
    }
    double la[3] = {0};
    if (getloadavg(la, 3) < 0) la[0] = -1;
    printf("rt_floor: %g Hz (period %.1f us), %g s per mode, %d hog(s), spin %g us, "
           "sched_rt_runtime_us %ld, load average %.2f before the hogs\n",
           g_fs, 1e6 / g_fs, g_seconds, hogs, g_spin_us, rt, la[0]);
    pid_t pids[64];
    int nh = 0;
    for (; nh < hogs && nh < 64; nh++) {
        pids[nh] = fork();
        if (pids[nh] == 0) {
            munlockall();
            volatile unsigned long x = 0;
            for (;;) x++;
        }
    }
    int all = !strcmp(mode, "all");
    if (all || !strcmp(mode, "sleep")) run_ticks("sleep (clock_nanosleep, SCHED_FIFO)", -1);
    if (all || !strcmp(mode, "sleepspin"))
        run_ticks("sleep+spin (SCHED_FIFO)", (int64_t)(g_spin_us * 1e3));
    if (all || !strcmp(mode, "pingpong"))
        run_pingpong("UDP ping-pong, host blocks in poll+recv (both SCHED_FIFO)", 0);
    if (all || !strcmp(mode, "pingpong-poll"))
        run_pingpong("UDP ping-pong, host sleeps+busy-polls (both SCHED_FIFO)", 1);
    for (int i = 0; i < nh; i++) kill(pids[i], SIGKILL);
    for (int i = 0; i < nh; i++) waitpid(pids[i], NULL, 0);
    return 0;
}
