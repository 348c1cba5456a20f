/*
 * rths lab controller, C99 reference (protocol version 1, docs/protocol.md).
 *
 * The controller side of the rths UDP lab protocol driving a trivial linear table: one
 * actuator "X1" on a uniaxial table, its displacement a first-order lag of the command
 * (time constant --tau), read back by an ideal LVDT. It owns the clock: once a host
 * STARTs an exchange it samples every 1/fs (absolute deadlines on CLOCK_MONOTONIC), sends
 * each tick's SAMPLE and applies the COMMAND that answers the previous one. A tick whose
 * command is late rides through on a command extrapolated from the last ones received
 * (least-squares polynomial, see "ride-through" below), for at most --predict-ticks samples,
 * then holds; a watchdog ramps the command to neutral along a half cosine when the host
 * goes silent.
 *
 * Build:  cc -std=c99 -O2 -Wall -Wextra -o rths_lab_controller rths_lab_controller.c -lm
 * Run:    ./rths_lab_controller --port 9000 [--fs 1024] [--tau 0.005] [--watchdog 0.1]
 *                               [--ramp 1.0] [--predict-ticks N] [--predict-order 2]
 *                               [--predict-window N]
 * It prints "serving ... on udp://127.0.0.1:PORT (...)" once it listens (--port 0: any free
 * port), then one line per event. See README.md for porting it to a real-time target.
 */
#define _POSIX_C_SOURCE 200809L
#include <arpa/inet.h>
#include <errno.h>
#include <math.h>
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#define MAGIC 0x53485452u /* "RTHS" little-endian */
#define VERSION 1
#define HEADER_SIZE 48
#define MAX_DATAGRAM 65000
#define N_IN 1
#define N_OUT 1
#define N_COUNTERS 9
#define PI 3.14159265358979323846
#define STROKE 0.0762 /* m: the actuator's stroke, the command's limit */
#define PRED_MAX_WINDOW 256
#define PRED_MAX_ORDER 3

enum { HELLO = 1, WELCOME, REFUSE, PING, PONG, START, SAMPLE, COMMAND, HEARTBEAT, STOP, ABORT,
       BYE, STATUS, STATUS_REPLY, DESCRIBE };
enum { EXCHANGING = 1, RAMPING = 2, NEUTRAL = 4, WATCHDOG = 8, ABORTED = 16,
       COMMAND_MISSED = 32, COMMAND_PREDICTED = 256 };
enum { C_COMMANDS, C_MISSED, C_LATE, C_DUPLICATE, C_OUT_OF_ORDER, C_TICKS_LATE, C_WATCHDOG,
       C_LATENESS_MAX_US, C_PREDICTED };
typedef enum { IDLE, CONNECTED, ARMED, EXCHANGE, RAMP } state_t;

typedef struct {
    uint16_t version, type;
    uint32_t seq, status, count, session;
    int64_t sample, host_ns, ctrl_ns;
} header_t;

/* -- little-endian encoding (portable to big-endian targets) ---------------------------- */
static void put_u16(unsigned char *p, uint16_t v) { p[0] = v & 0xff; p[1] = v >> 8; }
static void put_u32(unsigned char *p, uint32_t v) {
    for (int i = 0; i < 4; i++) p[i] = (v >> (8 * i)) & 0xff;
}
static void put_u64(unsigned char *p, uint64_t v) {
    for (int i = 0; i < 8; i++) p[i] = (v >> (8 * i)) & 0xff;
}
static uint16_t get_u16(const unsigned char *p) { return (uint16_t)(p[0] | (p[1] << 8)); }
static uint32_t get_u32(const unsigned char *p) {
    uint32_t v = 0;
    for (int i = 3; i >= 0; i--) v = (v << 8) | p[i];
    return v;
}
static uint64_t get_u64(const unsigned char *p) {
    uint64_t v = 0;
    for (int i = 7; i >= 0; i--) v = (v << 8) | p[i];
    return v;
}
static void put_f64(unsigned char *p, double x) { uint64_t v; memcpy(&v, &x, 8); put_u64(p, v); }
static double get_f64(const unsigned char *p) { uint64_t v = get_u64(p); double x; memcpy(&x, &v, 8); return x; }

static void pack(unsigned char *b, const header_t *h) {
    put_u32(b, MAGIC); put_u16(b + 4, h->version); put_u16(b + 6, h->type);
    put_u32(b + 8, h->seq); put_u32(b + 12, h->status); put_u64(b + 16, (uint64_t)h->sample);
    put_u64(b + 24, (uint64_t)h->host_ns); put_u64(b + 32, (uint64_t)h->ctrl_ns);
    put_u32(b + 40, h->count); put_u32(b + 44, h->session);
}
static int unpack(const unsigned char *b, size_t n, header_t *h) {
    if (n < HEADER_SIZE || get_u32(b) != MAGIC) return -1;
    h->version = get_u16(b + 4); h->type = get_u16(b + 6); h->seq = get_u32(b + 8);
    h->status = get_u32(b + 12); h->sample = (int64_t)get_u64(b + 16);
    h->host_ns = (int64_t)get_u64(b + 24); h->ctrl_ns = (int64_t)get_u64(b + 32);
    h->count = get_u32(b + 40); h->session = get_u32(b + 44);
    return 0;
}

/* -- ride-through: the command predicted when the host's is late ------------------------
 * Per channel, a polynomial of degree `order` in the sample index, fitted by least squares
 * to the last `window` commands received (at their own sample indices; late ones count),
 * evaluated at the sample whose command is missing; at most `max_ticks` past the newest
 * received, clipped to the stroke. (The predictor of Nakashima's predictor-corrector
 * scheme for real-time hybrid tests; docs/protocol.md, "A session".) */
static struct {
    int order, window, max_ticks, n, pos;
    int64_t s[PRED_MAX_WINDOW];
    double v[PRED_MAX_WINDOW][N_IN];
} P;

static void pred_reset(void) { P.n = P.pos = 0; }
static void pred_received(int64_t sample, const double *v) {
    if (P.n && sample <= P.s[(P.pos + P.window - 1) % P.window]) return;
    P.s[P.pos] = sample;
    for (int c = 0; c < N_IN; c++) P.v[P.pos][c] = v[c];
    P.pos = (P.pos + 1) % P.window;
    if (P.n < P.window) P.n++;
}
/* the prediction for `sample` into out[]; 0 (out untouched: hold) when it may not predict */
static int pred_predict(int64_t sample, double *out, double limit) {
    if (P.n == 0) return 0;
    int64_t newest = P.s[(P.pos + P.window - 1) % P.window];
    int64_t h = sample - newest;
    if (h < 1 || h > P.max_ticks) return 0;
    int p = P.order < P.n - 1 ? P.order : P.n - 1, m = p + 1;
    double x[PRED_MAX_WINDOW], M[PRED_MAX_ORDER + 1][PRED_MAX_ORDER + 2];
    for (int i = 0; i < P.n; i++)
        x[i] = (double)(P.s[(P.pos + P.window - P.n + i) % P.window] - newest) / P.window;
    /* normal equations (A^T A) z = a(t), t the target; the weights are w_i = A_i . z */
    double t = (double)h / P.window, tj = 1.0;
    for (int j = 0; j < m; j++, tj *= t) {
        for (int k = 0; k < m; k++) {
            double acc = 0.0;
            for (int i = 0; i < P.n; i++) acc += pow(x[i], j + k);
            M[j][k] = acc;
        }
        M[j][m] = tj;
    }
    for (int j = 0; j < m; j++) { /* Gauss-Jordan, partial pivoting */
        int piv = j;
        for (int r = j + 1; r < m; r++) if (fabs(M[r][j]) > fabs(M[piv][j])) piv = r;
        if (fabs(M[piv][j]) < 1e-300) return 0;
        for (int k = 0; k <= m; k++) { double tmp = M[j][k]; M[j][k] = M[piv][k]; M[piv][k] = tmp; }
        for (int r = 0; r < m; r++) {
            if (r == j) continue;
            double f = M[r][j] / M[j][j];
            for (int k = j; k <= m; k++) M[r][k] -= f * M[j][k];
        }
    }
    double pred[N_IN] = {0};
    for (int i = 0; i < P.n; i++) {
        double w = 0.0, xj = 1.0;
        for (int j = 0; j < m; j++, xj *= x[i]) w += xj * M[j][m] / M[j][j];
        int slot = (P.pos + P.window - P.n + i) % P.window;
        for (int c = 0; c < N_IN; c++) pred[c] += w * P.v[slot][c];
    }
    for (int c = 0; c < N_IN; c++) out[c] = fmax(-limit, fmin(limit, pred[c]));
    return 1;
}

/* -- the controller ---------------------------------------------------------------------- */
static struct {
    int sock;
    struct sockaddr_in peer;
    int has_peer;
    uint32_t session, seq;
    state_t state;
    double fs, tau, watchdog_s, ramp_s, session_timeout_s;
    double x, cmd, fresh, ramp_from;   /* table displacement, command applied, received */
    long ramp_i, ramp_n;
    int64_t k, k0, last_cmd_sample;
    int64_t t_next, last_cmd_ns, heard_ns, silent_ticks;
    uint32_t status_bits;
    double counters[N_COUNTERS];
    char boot_id[64];
} C;
static volatile sig_atomic_t stop_requested = 0;
static void on_signal(int s) { (void)s; stop_requested = 1; }

static int64_t now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (int64_t)t.tv_sec * 1000000000LL + t.tv_nsec;
}
static void event(const char *kind, const char *msg) {
    printf("%s: %s (sample %lld)\n", kind, msg, (long long)C.k);
    fflush(stdout);
}
static void send_to(const unsigned char *b, size_t n, const struct sockaddr_in *to) {
    sendto(C.sock, b, n, 0, (const struct sockaddr *)to, sizeof *to);
}
static uint32_t status_word(void) {
    uint32_t s = C.status_bits;
    if (C.state == EXCHANGE) s |= EXCHANGING;
    if (C.state == RAMP) s |= RAMPING;
    if (C.cmd == 0.0) s |= NEUTRAL;
    return s;
}
static void send_header(int type, int64_t sample, int64_t host_ns, int64_t ctrl_ns,
                        const struct sockaddr_in *to, uint32_t session) {
    unsigned char b[HEADER_SIZE];
    header_t h = {VERSION, (uint16_t)type, C.seq++, status_word(), 0, session, sample, host_ns, ctrl_ns};
    pack(b, &h);
    send_to(b, HEADER_SIZE, to);
}
static void send_json(int type, const char *json, const struct sockaddr_in *to, uint32_t session) {
    static unsigned char b[MAX_DATAGRAM];
    size_t n = strlen(json);
    header_t h = {VERSION, (uint16_t)type, C.seq++, 0, (uint32_t)n, session, 0, 0, 0};
    pack(b, &h);
    memcpy(b + HEADER_SIZE, json, n);
    send_to(b, HEADER_SIZE + n, to);
}
static void send_table(const struct sockaddr_in *to, uint32_t session) {
    char j[8192];
    const double stroke = STROKE, lvdt_range = 0.1016;
    snprintf(j, sizeof j,
        "{\"protocol\": 1, \"controller\": \"rths lab-kit C99 reference (linear table, tau %g s)\", "
        "\"fs\": %.17g, \"io_delay\": 1, "
        "\"inputs\": [{\"name\": \"X1\", \"unit\": \"m\", \"kind\": \"command\", \"limit\": %.17g, "
        "\"resolution\": 0.0, \"noise\": 0.0}], "
        "\"outputs\": [{\"name\": \"X1\", \"unit\": \"m\", \"kind\": \"lvdt\", \"limit\": %.17g, "
        "\"resolution\": 0.0, \"noise\": 0.0}], \"truth\": [], "
        "\"geometry\": {\"names\": [\"X1\"], \"pins\": [[0.0, 0.0, 0.0]], "
        "\"bases\": [[-1.0, 0.0, 0.0]], \"stroke\": [%.17g], \"dofs\": [0]}, "
        "\"interface_height\": 0.0, \"payload\": false, \"watchdog_s\": %.17g, "
        "\"ramp_s\": %.17g, \"session_timeout_s\": %.17g, "
        "\"clock\": {\"name\": \"monotonic\", \"boot_id\": \"%s\"}, "
        "\"counters\": [\"commands\", \"commands_missed\", \"commands_late\", "
        "\"commands_duplicate\", \"commands_out_of_order\", \"ticks_late\", "
        "\"watchdog_trips\", \"lateness_max_us\", \"commands_predicted\"], "
        "\"ride_through\": {\"predict_ticks\": %d, \"order\": %d, \"window\": %d}}",
        C.tau, C.fs, stroke, lvdt_range, stroke, C.watchdog_s, C.ramp_s, C.session_timeout_s,
        C.boot_id, P.max_ticks, P.order, P.window);
    send_json(WELCOME, j, to, session);
}
static void send_sample(int64_t t_sample) {
    unsigned char b[HEADER_SIZE + 8 * (N_OUT + N_COUNTERS)];
    header_t h = {VERSION, SAMPLE, C.seq++, status_word(), N_OUT + N_COUNTERS, C.session,
                  C.k, 0, t_sample};
    pack(b, &h);
    put_f64(b + HEADER_SIZE, C.x);
    for (int i = 0; i < N_COUNTERS; i++) put_f64(b + HEADER_SIZE + 8 * (N_OUT + i), C.counters[i]);
    if (C.has_peer) send_to(b, sizeof b, &C.peer);
}
static void begin_ramp(const char *why) {
    C.ramp_from = C.cmd;
    C.ramp_n = (long)fmax(1.0, round(C.ramp_s * C.fs));
    C.ramp_i = 0;
    if (C.state != EXCHANGE && C.state != RAMP) C.t_next = now_ns();
    C.state = RAMP;
    event("ramp", why);
}
/* one interval of the table with the applied command (exact ZOH of the first-order lag) */
static void advance(void) {
    double a = exp(-1.0 / (C.fs * C.tau));
    C.x = a * C.x + (1.0 - a) * C.cmd;
}

static int ours(const header_t *h, const struct sockaddr_in *from) {
    if (C.session && h->session == C.session && C.has_peer &&
        from->sin_addr.s_addr == C.peer.sin_addr.s_addr && from->sin_port == C.peer.sin_port) {
        C.heard_ns = now_ns();
        return 1;
    }
    return 0;
}

/* handle one datagram; a COMMAND for sample `need` while exchanging sets *have */
static void handle(const unsigned char *b, size_t n, const struct sockaddr_in *from,
                   int64_t need, int *have) {
    header_t h;
    if (unpack(b, n, &h) != 0) return;
    if (h.version != VERSION) {
        char j[160];
        snprintf(j, sizeof j, "{\"error\": \"protocol %u is not supported (this controller "
                 "speaks version 1)\"}", h.version);
        send_json(REFUSE, j, from, h.session);
        return;
    }
    switch (h.type) {
    case DESCRIBE: send_table(from, 0); return;
    case HELLO:
        if (C.state == RAMP || (C.session && (C.state == EXCHANGE || C.state == ARMED))) {
            send_json(REFUSE, C.state == RAMP ? "{\"error\": \"busy: ramping to neutral; try again\"}"
                                              : "{\"error\": \"busy: in a session; try again\"}",
                      from, h.session);
            return;
        }
        C.session = h.session; C.peer = *from; C.has_peer = 1; C.heard_ns = now_ns();
        C.state = CONNECTED; C.status_bits = 0;
        event("session", "a host opened a session");
        send_table(from, h.session);
        return;
    default: break;
    }
    if (!ours(&h, from)) return;
    switch (h.type) {
    case PING: send_header(PONG, 0, h.host_ns, now_ns(), from, C.session); break;
    case START:
        if (C.state == ARMED && h.sample == C.k0) { send_sample(now_ns()); break; }
        if (C.state != CONNECTED) break;
        C.status_bits &= ~(uint32_t)(WATCHDOG | ABORTED | COMMAND_MISSED | COMMAND_PREDICTED);
        C.k0 = C.k = h.sample; C.last_cmd_sample = h.sample - 1;
        pred_reset();
        C.state = ARMED;
        event("start", "exchange armed");
        send_sample(now_ns());
        break;
    case COMMAND: {
        if (h.count != N_IN || n != HEADER_SIZE + 8 * N_IN) break;
        double v = get_f64(b + HEADER_SIZE);
        if (!isfinite(v)) break;
        if (C.state == ARMED && h.sample == C.k0) {
            C.counters[C_COMMANDS] += 1;
            C.cmd = C.fresh = v; C.last_cmd_sample = h.sample; C.last_cmd_ns = now_ns();
            pred_received(h.sample, &v);
            C.silent_ticks = 0;
            C.k = C.k0 + 1; C.state = EXCHANGE; C.t_next = now_ns();
        } else if (C.state == EXCHANGE) {
            C.counters[C_COMMANDS] += 1;
            if (h.sample == need && !*have) { C.fresh = v; *have = 1; }
            else if (h.sample == need || h.sample == C.last_cmd_sample) C.counters[C_DUPLICATE] += 1;
            else if (h.sample < need && h.sample > C.last_cmd_sample) {
                C.counters[C_LATE] += 1;
                pred_received(h.sample, &v); /* too late to apply, not to predict from */
            }
            else C.counters[C_OUT_OF_ORDER] += 1;
        }
        break;
    }
    case STOP:
        if (C.state == EXCHANGE || C.state == ARMED) { C.state = CONNECTED; event("stop", "holding"); }
        send_header(HEARTBEAT, C.k, 0, now_ns(), from, C.session);
        break;
    case ABORT:
        if (C.state != RAMP) { C.status_bits |= ABORTED; begin_ramp("the host aborted"); }
        break;
    case BYE:
        event("bye", "the host closed the session");
        if (C.state != RAMP && (C.state == EXCHANGE || C.state == ARMED || C.cmd != 0.0))
            begin_ramp("the host left with the table displaced");
        else if (C.state != RAMP) C.state = IDLE;
        C.session = 0; C.has_peer = 0;
        break;
    default: break; /* HEARTBEAT: noted by ours() */
    }
}

/* receive for up to timeout_ns (0: only what is there) */
static void receive(int64_t timeout_ns, int64_t need, int *have) {
    static unsigned char b[MAX_DATAGRAM];
    for (;;) {
        struct pollfd p = {C.sock, POLLIN, 0};
        int ms = timeout_ns > 0 ? (int)((timeout_ns + 999999) / 1000000) : 0;
        if (poll(&p, 1, ms) <= 0) return;
        struct sockaddr_in from;
        socklen_t fl = sizeof from;
        ssize_t n = recvfrom(C.sock, b, sizeof b, 0, (struct sockaddr *)&from, &fl);
        if (n < 0) return;
        handle(b, (size_t)n, &from, need, have);
        timeout_ns = 0;
    }
}

static void sleep_until(int64_t t) {
    struct timespec ts = {(time_t)(t / 1000000000LL), (long)(t % 1000000000LL)};
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) == EINTR && !stop_requested) {}
}

static void tick(void) {
    const int64_t dt = (int64_t)llround(1e9 / C.fs);
    sleep_until(C.t_next);
    int64_t start = now_ns(), late = start - C.t_next;
    if (late > dt) C.counters[C_TICKS_LATE] += 1;
    if (late / 1e3 > C.counters[C_LATENESS_MAX_US]) C.counters[C_LATENESS_MAX_US] = late / 1e3;
    int64_t need = C.k - 1;
    int have = need == C.last_cmd_sample;
    receive(0, need, &have);
    while (C.state == EXCHANGE && !have && now_ns() < start + dt / 4)
        receive(start + dt / 4 - now_ns(), need, &have);
    if (C.state == EXCHANGE) {
        if (have) {
            C.cmd = C.fresh; C.last_cmd_sample = need; C.last_cmd_ns = start;
            C.silent_ticks = 0;
            pred_received(need, &C.cmd);
            C.status_bits &= ~(uint32_t)(COMMAND_MISSED | COMMAND_PREDICTED);
        } else {
            C.counters[C_MISSED] += 1;
            C.status_bits |= COMMAND_MISSED;
            if (pred_predict(need, &C.cmd, STROKE)) { /* ride through ... */
                C.counters[C_PREDICTED] += 1;
                C.status_bits |= COMMAND_PREDICTED;
            } else { /* ... or, past predict_ticks, hold */
                C.status_bits &= ~(uint32_t)COMMAND_PREDICTED;
            }
            /* the host's silence counted in ticks of this clock: a stall of the controller
             * itself is one late tick (the schedule restarts after it), not the host's */
            if (++C.silent_ticks / C.fs > C.watchdog_s) {
                C.counters[C_WATCHDOG] += 1;
                C.status_bits |= WATCHDOG;
                begin_ramp("watchdog: no command from the host");
            }
        }
    }
    if (C.state == RAMP) {
        C.ramp_i += 1;
        C.cmd = C.ramp_from * 0.5 * (1.0 + cos(PI * (double)C.ramp_i / (double)C.ramp_n));
        if (C.ramp_i >= C.ramp_n) C.cmd = 0.0;
    } else if (C.state != EXCHANGE) {
        return;
    }
    advance();
    send_sample(start);
    C.k += 1;
    C.t_next += dt;
    if (late > 10 * dt) C.t_next = start + dt; /* a stall: restart the schedule */
    if (C.state == RAMP && C.ramp_i >= C.ramp_n) {
        C.cmd = 0.0;
        event("neutral", "ramp done: the command is at zero, holding");
        C.state = C.session ? CONNECTED : IDLE;
    }
}

static double arg(int argc, char **argv, const char *name, double dflt) {
    for (int i = 1; i + 1 < argc; i++)
        if (strcmp(argv[i], name) == 0) return atof(argv[i + 1]);
    return dflt;
}

int main(int argc, char **argv) {
    memset(&C, 0, sizeof C);
    int port = (int)arg(argc, argv, "--port", 9000);
    C.fs = arg(argc, argv, "--fs", 1024.0);
    C.tau = arg(argc, argv, "--tau", 0.005);
    C.watchdog_s = arg(argc, argv, "--watchdog", 0.1);
    C.ramp_s = arg(argc, argv, "--ramp", 1.0);
    C.session_timeout_s = arg(argc, argv, "--session-timeout", 2.0);
    if (!(C.fs > 0 && C.tau > 0 && C.watchdog_s > 0 && C.ramp_s > 0) || port < 0 || port > 65535) {
        fprintf(stderr, "error: --fs, --tau, --watchdog, --ramp must be positive, --port 0-65535\n");
        return 2;
    }
    /* ride-through: by default 10 ms of prediction from a fit over the last 16 ms */
    P.order = (int)arg(argc, argv, "--predict-order", 2);
    P.max_ticks = (int)arg(argc, argv, "--predict-ticks", round(0.01 * C.fs));
    P.window = (int)arg(argc, argv, "--predict-window",
                        fmin(PRED_MAX_WINDOW, fmax(P.order + 1, round(0.016 * C.fs))));
    if (P.order < 0 || P.order > PRED_MAX_ORDER || P.window < P.order + 1
        || P.window > PRED_MAX_WINDOW || P.max_ticks < 0) {
        fprintf(stderr, "error: --predict-order must be 0-3, --predict-window at least order + 1 "
                "(at most 256), --predict-ticks 0 or more\n");
        return 2;
    }
    FILE *f = fopen("/proc/sys/kernel/random/boot_id", "r");
    if (f) {
        if (fgets(C.boot_id, sizeof C.boot_id, f)) C.boot_id[strcspn(C.boot_id, "\n")] = 0;
        fclose(f);
    }
    C.sock = socket(AF_INET, SOCK_DGRAM, 0);
    struct sockaddr_in a = {0};
    a.sin_family = AF_INET;
    a.sin_port = htons((uint16_t)port);
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (C.sock < 0 || bind(C.sock, (struct sockaddr *)&a, sizeof a) != 0) {
        fprintf(stderr, "error: cannot listen on 127.0.0.1:%d (%s)\n", port, strerror(errno));
        return 2;
    }
    socklen_t al = sizeof a;
    getsockname(C.sock, (struct sockaddr *)&a, &al);
    signal(SIGINT, on_signal);
    signal(SIGTERM, on_signal);
    printf("serving rths lab-kit C99 reference on udp://127.0.0.1:%d (%g Hz, 1 inputs, 1 outputs;"
           " watchdog %g ms, ramp %g s)\n", ntohs(a.sin_port), C.fs, C.watchdog_s * 1e3, C.ramp_s);
    fflush(stdout);
    while (!(stop_requested && C.state != RAMP && C.cmd == 0.0)) {
        if (stop_requested && C.state != RAMP) begin_ramp("the controller is stopping");
        if (C.state == EXCHANGE || C.state == RAMP) {
            tick();
        } else {
            int have = 0;
            receive(50000000, -1, &have);
            if ((C.state == CONNECTED || C.state == ARMED) &&
                (now_ns() - C.heard_ns) / 1e9 > C.session_timeout_s) {
                event("session_timeout", "the host went silent; session dropped");
                if (C.cmd != 0.0) begin_ramp("session timed out with the table displaced");
                else C.state = IDLE;
                C.session = 0; C.has_peer = 0;
            }
        }
    }
    close(C.sock);
    return 0;
}
