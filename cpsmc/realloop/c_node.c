/* The nodes of cpsmc's real loop in C (cpsmc loop --nodes c, --nodes all-c).
 *
 * Built by cpsmc.realloop.c_nodes with the scenario's generated loop (psmc.h, psmc.c), the
 * simulated plant's constants (node_plant.h) and libcrypto. One program, four roles:
 * `node controller`, `node actuator`, `node plant` or `node relay`. It speaks the protocol
 * of the Python nodes (cpsmc/realloop/node.py) with the orchestrator and the datagram of
 * docs/real-loop.md with its peers:
 *
 * - stdin: "ROLE RX_FD TX_FD STEPS PERIOD_NS KEY_HEX|- RUN_HEX", then the role's numbers
 *   (the controller's steady states of a reference; the actuator's limits; the plant's
 *   disturbance; a relay's link and plan); the
 *   sockets are bound and connected by the orchestrator, and the key and the run nonce
 *   never touch disk; it then prints {"event":"ready"} and reads {"t0": NS}, the shared
 *   start time;
 * - step k starts at t0 + (k + phase) period (plant 0, S-C 0.05, controller 0.25, C-A
 *   0.45, actuator 0.7);
 * - stdout: one JSON line per step, packet and rejected datagram, a last "end" line.
 *
 * Memory is allocated before t0 and never after; every datagram is checked (length, magic,
 * version, link, run nonce, hop, size, HMAC-SHA256 tag, finite values, sequence number in
 * range and not seen before) before its payload is used. */
#define _POSIX_C_SOURCE 200809L
#include <sys/select.h>
#include "psmc.h"
#include "node_plant.h"

#include <errno.h>
#include <math.h>
#include <openssl/crypto.h>
#include <openssl/evp.h>
#include <openssl/hmac.h>
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>
#ifdef __linux__
#include <sched.h>
#include <sys/prctl.h>
#endif

#define HEADER 48
#define TAG 16
#define NONCE 16
#define MAX_VALUES 4096
#define MAX_DATAGRAM (HEADER + 8 * MAX_VALUES + TAG)
#define EARLY 256 /* packets stamped after the current step, kept for later */
#define MAX_KEY_BYTES 256 /* the longest key (cpsmc.realloop.c_nodes.MAX_KEY_BYTES) */
#define MAX_PERIOD_NS 10000000000LL /* 10 s, the real loop's longest period */
#define MAX_REJECTED_ROWS 20000

enum { PLANT = 0, SC = 1, CONTROLLER = 2, CA = 3, ACTUATOR = 4 };
enum { LINK_STATE = 0, LINK_SEQUENCE = 1, LINK_INPUT = 2 };

static volatile sig_atomic_t stop_requested = 0;
static int realtime = 0; /* SCHED_FIFO was granted */
static void on_signal(int signum) { (void)signum; stop_requested = 1; }

typedef struct {
    int64_t seq, stamp, sent;
    int count;
    double values[PSMC_M * PSMC_N_INPUTS > PSMC_N_STATES + PSMC_N_INPUTS ? PSMC_M * PSMC_N_INPUTS
                                                                          : PSMC_N_STATES + PSMC_N_INPUTS];
} packet;

typedef struct {
    const char *role;
    int rx, tx, steps, signed_key, in_src, in_dst, out_src, out_dst, in_link, out_link, size;
    int64_t period, t0, deadline;
    unsigned char key[MAX_KEY_BYTES], run[NONCE];
    size_t key_length;
    unsigned char *seen;           /* seen[seq]: accepted once in this run */
    long rejected[16];             /* by reason */
    long rows_logged, send_failed;
    pid_t parent;
} node;

static const char *REASONS[] = {"truncated", "bad_magic",   "bad_version", "bad_link",  "bad_length",
                                "unsigned",  "bad_tag",     "wrong_run",   "wrong_hop", "not_finite",
                                "wrong_link", "wrong_size", "replayed",    "out_of_range"};
enum {
    TRUNCATED, BAD_MAGIC, BAD_VERSION, BAD_LINK, BAD_LENGTH, UNSIGNED, BAD_TAG, WRONG_RUN, WRONG_HOP,
    NOT_FINITE, WRONG_LINK, WRONG_SIZE, REPLAYED, OUT_OF_RANGE, N_REASONS
};
/* the link each hop carries (source, destination) */
static int hop_link(int source, int destination)
{
    if ((source == PLANT && destination == SC) || (source == SC && destination == CONTROLLER)) return LINK_STATE;
    if ((source == CONTROLLER && destination == CA) || (source == CA && destination == ACTUATOR)) return LINK_SEQUENCE;
    if (source == ACTUATOR && destination == PLANT) return LINK_INPUT;
    return -1;
}

static int64_t now_ns(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (int64_t)t.tv_sec * 1000000000 + t.tv_nsec;
}

static void put32(unsigned char *p, uint32_t v) { int i; for (i = 0; i < 4; ++i) p[i] = (unsigned char)(v >> (8 * i)); }
static void put64(unsigned char *p, uint64_t v) { int i; for (i = 0; i < 8; ++i) p[i] = (unsigned char)(v >> (8 * i)); }
static uint64_t get64(const unsigned char *p) { uint64_t v = 0; int i; for (i = 7; i >= 0; --i) v = (v << 8) | p[i]; return v; }
static uint32_t get32(const unsigned char *p) { uint32_t v = 0; int i; for (i = 3; i >= 0; --i) v = (v << 8) | p[i]; return v; }

static int alive(const node *n)
{
    return !stop_requested && getppid() == n->parent && now_ns() < n->deadline;
}

static void emit_rejected(node *n, int reason, const packet *p)
{
    n->rejected[reason] += 1;
    if (n->rows_logged >= MAX_REJECTED_ROWS) return;
    n->rows_logged += 1;
    if (p)
        printf("{\"event\":\"rejected\",\"node\":\"%s\",\"link\":\"%s\",\"seq\":%lld,\"stamp\":%lld,"
               "\"sent_ns\":%lld,\"outcome\":\"%s\"}\n",
               n->role, n->in_link == LINK_STATE ? "sc" : n->in_link == LINK_SEQUENCE ? "ca" : "input",
               (long long)p->seq, (long long)p->stamp,
               (long long)p->sent, REASONS[reason]);
    else
        printf("{\"event\":\"rejected\",\"node\":\"%s\",\"link\":null,\"seq\":null,\"stamp\":null,"
               "\"sent_ns\":null,\"outcome\":\"%s\"}\n", n->role, REASONS[reason]);
}

static void print_rejected(const node *n)
{
    int r, first = 1;
    printf("{");
    for (r = 0; r < N_REASONS; ++r) {
        if (!n->rejected[r]) continue;
        printf("%s\"%s\":%ld", first ? "" : ",", REASONS[r], n->rejected[r]);
        first = 0;
    }
    if (n->send_failed) printf("%s\"send_failed\":%ld", first ? "" : ",", n->send_failed);
    printf("}");
}

/* the datagram's packet, or -1 - reason */
static int decode(node *n, const unsigned char *data, size_t length, packet *p)
{
    int link, flags, source, destination, count, i;
    size_t end;
    if (length < HEADER) return -1 - TRUNCATED;
    if (memcmp(data, "CPSM", 4) != 0) return -1 - BAD_MAGIC;
    if (data[4] != 2) return -1 - BAD_VERSION;
    link = data[5];
    flags = data[6];
    source = data[7];
    destination = data[8];
    if (link > 2) return -1 - BAD_LINK;
    count = data[44] | (data[45] << 8);
    end = HEADER + 8 * (size_t)count;
    if (length != end + ((flags & 1) ? TAG : 0)) return -1 - BAD_LENGTH;
    if (n->signed_key && !(flags & 1)) return -1 - UNSIGNED;
    if (memcmp(data + 12, n->run, NONCE) != 0) return -1 - WRONG_RUN;
    if (source != n->in_src || destination != n->in_dst) return -1 - WRONG_HOP;
    if (hop_link(source, destination) != link) return -1 - WRONG_LINK;
    if (count > MAX_VALUES) return -1 - WRONG_SIZE;
    if (n->signed_key) {
        unsigned char tag[EVP_MAX_MD_SIZE];
        unsigned int tag_length = 0;
        if (!HMAC(EVP_sha256(), n->key, (int)n->key_length, data, end, tag, &tag_length) ||
            CRYPTO_memcmp(tag, data + end, TAG) != 0)
            return -1 - BAD_TAG;
    }
    p->seq = get32(data + 28);
    p->stamp = (int32_t)get32(data + 32);
    p->sent = (int64_t)get64(data + 36);
    p->count = count;
    for (i = 0; i < count; ++i) { /* read in place: nothing is stored before the size is known */
        uint64_t bits = get64(data + HEADER + 8 * (size_t)i);
        double value;
        memcpy(&value, &bits, sizeof bits);
        if (!isfinite(value)) return -1 - NOT_FINITE;
    }
    /* what the Python nodes check after the tag, in their order; then the copy fits */
    if (count != n->size) return -1 - WRONG_SIZE;
    for (i = 0; i < count; ++i) {
        uint64_t bits = get64(data + HEADER + 8 * (size_t)i);
        memcpy(&p->values[i], &bits, sizeof bits);
    }
    return 0;
}

static void send_packet_at(node *n, int64_t seq, int64_t stamp, const double *values, int count, int64_t sent);

static void send_packet(node *n, int64_t seq, int64_t stamp, const double *values, int count)
{
    send_packet_at(n, seq, stamp, values, count, now_ns());
}

static void send_packet_at(node *n, int64_t seq, int64_t stamp, const double *values, int count, int64_t sent)
{
    static unsigned char data[MAX_DATAGRAM];
    size_t end = HEADER + 8 * (size_t)count, length = end;
    int i;
    memset(data, 0, HEADER);
    memcpy(data, "CPSM", 4);
    data[4] = 2;
    data[5] = (unsigned char)n->out_link;
    data[6] = n->signed_key ? 1 : 0;
    data[7] = (unsigned char)n->out_src;
    data[8] = (unsigned char)n->out_dst;
    memcpy(data + 12, n->run, NONCE);
    put32(data + 28, (uint32_t)seq);
    put32(data + 32, (uint32_t)(int32_t)stamp);
    put64(data + 36, (uint64_t)sent);
    data[44] = (unsigned char)(count & 0xff);
    data[45] = (unsigned char)(count >> 8);
    for (i = 0; i < count; ++i) {
        uint64_t bits;
        memcpy(&bits, &values[i], sizeof bits);
        put64(data + HEADER + 8 * (size_t)i, bits);
    }
    if (n->signed_key) {
        unsigned char tag[EVP_MAX_MD_SIZE];
        unsigned int tag_length = 0;
        HMAC(EVP_sha256(), n->key, (int)n->key_length, data, end, tag, &tag_length);
        memcpy(data + end, tag, TAG);
        length += TAG;
    }
    if (send(n->tx, data, length, 0) < 0) n->send_failed += 1;
}

/* every genuine datagram waiting, each sequence number once, into out (at most room) */
static int receive(node *n, packet *out, int room)
{
    static unsigned char data[MAX_DATAGRAM + 1];
    int got = 0;
    for (;;) {
        packet p;
        int code;
        ssize_t length = recv(n->rx, data, sizeof data, MSG_DONTWAIT);
        if (length < 0) break;
        code = decode(n, data, (size_t)length, &p);
        if (code < 0) {
            emit_rejected(n, -1 - code, NULL);
            continue;
        }
        if (p.seq < 0 || p.seq > n->steps) {
            emit_rejected(n, OUT_OF_RANGE, &p);
            continue;
        }
        if (n->seen[p.seq]) {
            emit_rejected(n, REPLAYED, &p);
            continue;
        }
        n->seen[p.seq] = 1;
        if (got < room) out[got++] = p;
    }
    return got;
}

/* sleep until when (absolute CLOCK_MONOTONIC ns), waking every 50 ms to check that the
 * node may go on; 0 if it must stop */
static int wait_until(const node *n, int64_t when)
{
    while (alive(n)) {
        int64_t now = now_ns(), target;
        struct timespec t;
        if (now >= when) return 1;
        target = when - now > 50000000 ? now + 50000000 : when;
        t.tv_sec = (time_t)(target / 1000000000);
        t.tv_nsec = (long)(target % 1000000000);
        clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &t, NULL);
    }
    return 0;
}

static int64_t scheduled(const node *n, int k, double phase)
{
    return n->t0 + (int64_t)llround(((double)k + phase) * (double)n->period);
}

static void emit_step_start(int64_t when, int64_t started)
{
    printf("{\"event\":\"step\",\"scheduled\":%lld,\"started\":%lld,", (long long)when, (long long)started);
}

static void emit_step_end(const node *n)
{
    printf("\"finished\":%lld,\"rejected\":", (long long)now_ns());
    print_rejected(n);
    printf("}\n");
    fflush(stdout);
}

/* the start of the last line, up to the role's totals */
static void emit_end_start(const node *n)
{
    printf("{\"event\":\"end\",\"stopped\":%s,\"realtime\":%s,\"rejected\":", stop_requested ? "true" : "false",
           realtime ? "true" : "false");
    print_rejected(n);
}

static int by_stamp(const void *a, const void *b)
{
    const packet *x = a, *y = b;
    return (x->stamp > y->stamp) - (x->stamp < y->stamp);
}

static int by_seq(const void *a, const void *b)
{
    const packet *x = a, *y = b;
    return (x->seq > y->seq) - (x->seq < y->seq);
}

/* about: NULL (the origin) or steps x (n + m): x_s, then u_s, of the reference at each stamp */
static void run_controller(node *n, const double *about)
{
    int n_values = PSMC_N_STATES + PSMC_N_INPUTS, j, i;
    double *held = malloc(sizeof(double) * (size_t)n->steps * (size_t)n_values);
    unsigned char *have = calloc((size_t)n->steps, 1);
    packet *arrived = malloc(sizeof(packet) * (EARLY + 1024)), *early = malloc(sizeof(packet) * EARLY);
    double U[PSMC_M * PSMC_N_INPUTS];
    int n_early = 0, cached = -1;
    long computed = 0, sent = 0, stale = 0;
    int64_t newest = -1;
    if (!held || !have || !arrived || !early) exit(5);
    for (j = 0; j < n->steps; ++j) {
        int64_t when = scheduled(n, j, 0.25), started;
        int got, kept = 0;
        if (!wait_until(n, when)) break;
        started = now_ns();
        memcpy(arrived, early, sizeof(packet) * (size_t)n_early);
        got = n_early + receive(n, arrived + n_early, 1024);
        qsort(arrived, (size_t)got, sizeof(packet), by_stamp);
        for (i = 0; i < got; ++i) {
            packet *p = &arrived[i];
            if (p->stamp > j && p->stamp < n->steps) { /* the controller runs late: keep it */
                if (kept < EARLY) early[kept++] = *p;
                continue;
            }
            if (p->stamp < 0 || p->stamp >= n->steps || have[p->stamp]) {
                stale += 1;
                continue;
            }
            memcpy(held + (size_t)p->stamp * (size_t)n_values, p->values, sizeof(double) * (size_t)n_values);
            have[p->stamp] = 1;
            if (p->stamp > newest) newest = p->stamp;
        }
        n_early = kept;
        if (newest >= 0) {
            if (cached != newest) { /* law (23) on the newest state: x(stamp) */
                const double *state = held + (size_t)newest * (size_t)n_values;
                if (about) { /* about the steady state in force at the stamp: u_s + U(x - x_s) */
                    const double *xs = about + (size_t)newest * (size_t)n_values, *us = xs + PSMC_N_STATES;
                    double dx[PSMC_N_STATES];
                    int e;
                    for (i = 0; i < PSMC_N_STATES; ++i) dx[i] = state[i] - xs[i];
                    psmc_sequence(dx, U);
                    for (e = 0; e < PSMC_M; ++e)
                        for (i = 0; i < PSMC_N_INPUTS; ++i) U[e * PSMC_N_INPUTS + i] += us[i];
                } else {
                    psmc_sequence(state, U);
                }
                cached = (int)newest;
                computed += 1;
            }
            send_packet(n, j, cached, U, PSMC_M * PSMC_N_INPUTS);
            sent += 1;
        }
        emit_step_start(when, started);
        printf("\"j\":%d,\"newest\":%lld,", j, (long long)newest);
        emit_step_end(n);
    }
    emit_end_start(n);
    printf(",\"rows_omitted\":%ld,\"computed\":%ld,\"sent\":%ld,\"stale_states\":%ld,\"M\":%d}\n",
           0L, computed, sent, stale, PSMC_M);
    fflush(stdout);
}

static void run_actuator(node *n, const double *u_min, const double *u_max)
{
    static const char *SELECTIONS[] = {"entry", "hold-last", "zero", "zero"};
    packet *arrived = malloc(sizeof(packet) * (EARLY + 1024)), *early = malloc(sizeof(packet) * EARLY);
    psmc_actuator actuator;
    int n_early = 0, k, i;
    long stale = 0;
    int64_t newest_seq = -1, newest_seq_stamp = -1;
    if (!arrived || !early) exit(5);
    psmc_actuator_init(&actuator);
    for (k = 0; k < n->steps; ++k) {
        int64_t when = scheduled(n, k, 0.7), started;
        int got, kept = 0, code;
        double u[PSMC_N_INPUTS];
        if (!wait_until(n, when)) break;
        started = now_ns();
        memcpy(arrived, early, sizeof(packet) * (size_t)n_early);
        got = n_early + receive(n, arrived + n_early, 1024);
        qsort(arrived, (size_t)got, sizeof(packet), by_seq);
        for (i = 0; i < got; ++i) {
            packet *p = &arrived[i];
            if (p->stamp > k) { /* stamped after this step: the actuator runs late */
                if (kept < EARLY) early[kept++] = *p;
                continue;
            }
            if (p->seq > newest_seq) {
                newest_seq = p->seq;
                newest_seq_stamp = p->stamp;
            }
            if (!psmc_actuator_receive(&actuator, p->stamp, p->values)) stale += 1; /* the logic ZOH */
        }
        n_early = kept;
        code = psmc_actuator_output(&actuator, k, u);
        for (i = 0; i < PSMC_N_INPUTS; ++i) { /* the actuator's limits */
            if (u_min && u[i] < u_min[i]) u[i] = u_min[i];
            if (u_max && u[i] > u_max[i]) u[i] = u_max[i];
        }
        send_packet(n, k, k, u, PSMC_N_INPUTS);
        emit_step_start(when, started);
        printf("\"k\":%d,\"applied\":%lld,\"lumped\":%lld,\"ca\":%lld,\"selection\":\"%s\",", k,
               (long long)(actuator.stamp >= 0 ? k - actuator.stamp : -1),
               (long long)(newest_seq_stamp >= 0 ? k - newest_seq_stamp : -1),
               (long long)(newest_seq >= 0 ? k - newest_seq : -1), SELECTIONS[code & 3]);
        emit_step_end(n);
    }
    emit_end_start(n);
    printf(",\"rows_omitted\":0,\"stale_sequences\":%ld}\n", stale);
    fflush(stdout);
}

/* wait for a datagram until when (ns), at most; 1 if one is waiting */
static int readable_until(const node *n, int64_t when)
{
    fd_set set;
    struct timespec t;
    int64_t left = when - now_ns();
    if (left < 0) left = 0;
    if (left > 50000000) left = 50000000;
    t.tv_sec = (time_t)(left / 1000000000);
    t.tv_nsec = (long)(left % 1000000000);
    FD_ZERO(&set);
    FD_SET(n->rx, &set);
    return pselect(n->rx + 1, &set, NULL, NULL, &t, NULL) > 0;
}

static void print_vector(const char *name, const double *v, int count)
{
    int i;
    printf("\"%s\":[", name);
    for (i = 0; i < count; ++i) printf("%s%.17g", i ? "," : "", v[i]);
    printf("],");
}

/* the simulated plant and its sensor: x(k+1) = A x(k) + B u(k) + w(k), the input u(k)
 * awaited up to two periods, the last one held when it never comes */
static void run_plant(node *n, const double *w)
{
    double x[PSMC_N_STATES], u_before[PSMC_N_INPUTS], payload[PSMC_N_STATES + PSMC_N_INPUTS];
    double *inputs = malloc(sizeof(double) * ((size_t)n->steps + 1) * PSMC_N_INPUTS);
    unsigned char *have = calloc((size_t)n->steps + 1, 1);
    packet *arrived = malloc(sizeof(packet) * 1024);
    int k, i, j;
    if (!inputs || !have || !arrived) exit(5);
    memcpy(x, NODE_X0, sizeof x);
    memcpy(u_before, NODE_U_PREV0, sizeof u_before);
    for (k = 0; k <= n->steps; ++k) {
        int64_t when = scheduled(n, k, 0.0), started;
        int late = 0, missing = 0, finite = 1;
        const double *u = NULL;
        if (!wait_until(n, when)) break;
        started = now_ns();
        if (k > 0) {
            int64_t grace = scheduled(n, k, 2.0);
            for (;;) { /* u(k-1) left the actuator at phase 0.7 of step k-1 */
                int got = receive(n, arrived, 1024);
                for (i = 0; i < got; ++i) {
                    if (arrived[i].seq < 0 || arrived[i].seq > n->steps) continue;
                    memcpy(inputs + (size_t)arrived[i].seq * PSMC_N_INPUTS, arrived[i].values,
                           sizeof(double) * PSMC_N_INPUTS);
                    have[arrived[i].seq] = 1;
                }
                if (have[k - 1] || now_ns() >= grace || !alive(n)) break;
                readable_until(n, grace);
            }
            late = now_ns() > scheduled(n, k, 0.1);
            if (have[k - 1]) {
                u = inputs + (size_t)(k - 1) * PSMC_N_INPUTS;
            } else {
                missing = 1;
                u = u_before;
            }
            {
                double next[PSMC_N_STATES];
                for (i = 0; i < PSMC_N_STATES; ++i) {
                    double a = 0.0, b = 0.0;
                    for (j = 0; j < PSMC_N_STATES; ++j) a += NODE_A[i][j] * x[j];
                    for (j = 0; j < PSMC_N_INPUTS; ++j) b += NODE_B[i][j] * u[j];
                    next[i] = a + b + (w ? w[(size_t)(k - 1) * PSMC_N_STATES + (size_t)i] : 0.0);
                }
                memcpy(x, next, sizeof x);
            }
            memmove(u_before, u, sizeof u_before);
        }
        for (i = 0; i < PSMC_N_STATES; ++i) finite &= isfinite(x[i]) != 0;
        if (k < n->steps && finite) {
            memcpy(payload, x, sizeof x);
            memcpy(payload + PSMC_N_STATES, u_before, sizeof u_before);
            send_packet(n, k, k, payload, PSMC_N_STATES + PSMC_N_INPUTS);
        }
        emit_step_start(when, started);
        printf("\"k\":%d,", k);
        print_vector("x", x, PSMC_N_STATES);
        if (u)
            print_vector("u", u_before, PSMC_N_INPUTS);
        else
            printf("\"u\":null,");
        printf("\"late\":%s,\"missing\":%s,", late ? "true" : "false", missing ? "true" : "false");
        emit_step_end(n);
        if (!finite) break;
    }
    emit_end_start(n);
    printf(",\"rows_omitted\":0}\n");
    fflush(stdout);
}

typedef struct {
    int64_t when, index;
    packet p;
} delivery;

/* a link: each packet forwarded, re-signed for the next hop, at the phase of the step its
 * plan gives (target[seq] < 0: dropped) */
static void run_relay(node *n, const char *link, const int64_t *target, double phase, double receive_phase)
{
    delivery *queue = malloc(sizeof(delivery) * ((size_t)n->steps + 2));
    packet *arrived = malloc(sizeof(packet) * 1024);
    int queued = 0, count = 0, i;
    int64_t end = scheduled(n, n->steps + 1, 0.0);
    if (!queue || !arrived) exit(5);
    while (alive(n) && (now_ns() < end || queued)) {
        int64_t next = queued ? queue[0].when : now_ns() + 50000000;
        if (readable_until(n, next)) {
            int got = receive(n, arrived, 1024);
            for (i = 0; i < got; ++i) {
                packet *p = &arrived[i];
                int index = count++, slot;
                printf("{\"event\":\"packet\",\"index\":%d,\"link\":\"%s\",\"seq\":%lld,\"stamp\":%lld,"
                       "\"sent_ns\":%lld}\n", index, link, (long long)p->seq, (long long)p->stamp,
                       (long long)p->sent);
                fflush(stdout);
                if (p->seq > n->steps - 1 || target[p->seq] < 0 || queued > n->steps) continue;
                /* into the queue, ordered by (when, index) */
                slot = queued++;
                queue[slot].when = scheduled(n, (int)target[p->seq], phase);
                queue[slot].index = index;
                queue[slot].p = *p;
                while (slot > 0 && (queue[slot - 1].when > queue[slot].when)) {
                    delivery tmp = queue[slot - 1];
                    queue[slot - 1] = queue[slot];
                    queue[slot] = tmp;
                    --slot;
                }
            }
        } else if (queued && queue[0].when > now_ns()) {
            wait_until(n, queue[0].when); /* the rest of the wait, exactly */
        }
        while (queued && queue[0].when <= now_ns()) {
            delivery d = queue[0];
            int64_t delivered, step;
            double slot;
            memmove(queue, queue + 1, sizeof(delivery) * (size_t)(queued - 1));
            --queued;
            send_packet_at(n, d.p.seq, d.p.stamp, d.p.values, d.p.count, d.p.sent);
            delivered = now_ns();
            slot = floor((double)(delivered - n->t0) / (double)n->period - phase);
            step = (int64_t)slot;
            printf("{\"event\":\"delivered\",\"index\":%lld,\"delivered_ns\":%lld,\"delay_samples\":%lld,"
                   "\"late\":%s}\n", (long long)d.index, (long long)delivered,
                   (long long)((step > d.p.seq ? step : d.p.seq) - d.p.seq),
                   delivered > scheduled(n, (int)target[d.p.seq], receive_phase) ? "true" : "false");
            fflush(stdout);
        }
    }
    emit_end_start(n);
    printf(",\"rows_omitted\":0}\n");
    fflush(stdout);
}

static int hex(const char *text, unsigned char *out, size_t room, size_t *length)
{
    size_t i, n = strlen(text);
    if (n % 2 || n / 2 > room) return 0;
    for (i = 0; i < n / 2; ++i) {
        unsigned int byte;
        if (sscanf(text + 2 * i, "%2x", &byte) != 1) return 0;
        out[i] = (unsigned char)byte;
    }
    *length = n / 2;
    return 1;
}

int main(int argc, char **argv)
{
    node n;
    char role[32], key[2 * MAX_KEY_BYTES + 2], run[64], line[256], link[8] = "";
    long long period;
    size_t run_length;
    double u_min[PSMC_N_INPUTS], u_max[PSMC_N_INPUTS], *w = NULL, *about = NULL;
    int64_t *target = NULL;
    int limits = 0, has_w = 0, has_about = 0, i;
    const char *t0_text;
    (void)argc;
    (void)argv;
    memset(&n, 0, sizeof n);
    n.parent = getppid();
    if (scanf("%31s %d %d %d %lld %513s %63s", role, &n.rx, &n.tx, &n.steps, &period, key, run) != 7) return 4;
    if (n.steps < 1 || n.steps > 100000000) return 4;
    if (period <= 0 || period > MAX_PERIOD_NS) { /* (steps + 5) periods must fit in int64 ns */
        fprintf(stderr, "c_node: period %lld ns must be in (0, %lld]\n", period, (long long)MAX_PERIOD_NS);
        return 4;
    }
    if (strcmp(key, "-") != 0 && strlen(key) > 2 * MAX_KEY_BYTES) {
        fprintf(stderr, "c_node: the key is longer than %d bytes, the most the C nodes take\n", MAX_KEY_BYTES);
        return 4;
    }
    if (strcmp(role, "actuator") == 0) {
        if (scanf("%d", &limits) != 1) return 4;
        if (limits) /* the actuator's saturation: m lows, then m highs */
            for (i = 0; i < 2 * PSMC_N_INPUTS; ++i)
                if (scanf("%lf", i < PSMC_N_INPUTS ? &u_min[i] : &u_max[i - PSMC_N_INPUTS]) != 1) return 4;
    } else if (strcmp(role, "plant") == 0) {
        if (scanf("%d", &has_w) != 1) return 4;
        if (has_w) { /* the disturbance, steps x n, drawn by the orchestrator */
            w = malloc(sizeof(double) * (size_t)n.steps * PSMC_N_STATES);
            if (!w) return 5;
            for (i = 0; i < n.steps * PSMC_N_STATES; ++i)
                if (scanf("%lf", &w[i]) != 1) return 4;
        }
    } else if (strcmp(role, "relay") == 0) { /* "sc" or "ca", then the plan: steps targets */
        if (scanf("%7s", link) != 1 || (strcmp(link, "sc") != 0 && strcmp(link, "ca") != 0)) return 4;
        target = malloc(sizeof(int64_t) * (size_t)n.steps);
        if (!target) return 5;
        for (i = 0; i < n.steps; ++i) {
            long long value;
            if (scanf("%lld", &value) != 1) return 4;
            target[i] = value;
        }
    } else if (strcmp(role, "controller") == 0) {
        if (scanf("%d", &has_about) != 1) return 4;
        if (has_about) { /* the steady states of the reference, steps x (n + m) */
            about = malloc(sizeof(double) * (size_t)n.steps * (PSMC_N_STATES + PSMC_N_INPUTS));
            if (!about) return 5;
            for (i = 0; i < n.steps * (PSMC_N_STATES + PSMC_N_INPUTS); ++i)
                if (scanf("%lf", &about[i]) != 1) return 4;
        }
    } else {
        return 4;
    }
    if (!fgets(line, sizeof line, stdin)) return 4; /* the end of the configuration line */
    n.period = period;
    n.role = strcmp(role, "relay") == 0 ? (strcmp(link, "sc") == 0 ? "sc" : "ca")
             : strcmp(role, "controller") == 0 ? "controller"
             : strcmp(role, "plant") == 0 ? "plant" : "actuator";
    n.signed_key = strcmp(key, "-") != 0;
    if (n.signed_key && !hex(key, n.key, sizeof n.key, &n.key_length)) return 4;
    if (!hex(run, n.run, NONCE, &run_length) || run_length != NONCE) return 4;
    if (strcmp(n.role, "controller") == 0) {
        n.in_src = SC; n.in_dst = CONTROLLER; n.out_src = CONTROLLER; n.out_dst = CA;
        n.in_link = LINK_STATE; n.out_link = LINK_SEQUENCE; n.size = PSMC_N_STATES + PSMC_N_INPUTS;
    } else if (strcmp(n.role, "actuator") == 0) {
        n.in_src = CA; n.in_dst = ACTUATOR; n.out_src = ACTUATOR; n.out_dst = PLANT;
        n.in_link = LINK_SEQUENCE; n.out_link = LINK_INPUT; n.size = PSMC_M * PSMC_N_INPUTS;
    } else if (strcmp(n.role, "plant") == 0) {
        n.in_src = ACTUATOR; n.in_dst = PLANT; n.out_src = PLANT; n.out_dst = SC;
        n.in_link = LINK_INPUT; n.out_link = LINK_STATE; n.size = PSMC_N_INPUTS;
    } else if (strcmp(n.role, "sc") == 0) {
        n.in_src = PLANT; n.in_dst = SC; n.out_src = SC; n.out_dst = CONTROLLER;
        n.in_link = LINK_STATE; n.out_link = LINK_STATE; n.size = PSMC_N_STATES + PSMC_N_INPUTS;
    } else {
        n.in_src = CONTROLLER; n.in_dst = CA; n.out_src = CA; n.out_dst = ACTUATOR;
        n.in_link = LINK_SEQUENCE; n.out_link = LINK_SEQUENCE; n.size = PSMC_M * PSMC_N_INPUTS;
    }
    n.seen = calloc((size_t)n.steps + 1, 1);
    if (!n.seen) return 5;
    signal(SIGTERM, on_signal);
    signal(SIGINT, on_signal);
    signal(SIGPIPE, SIG_IGN);
#ifdef __linux__
    prctl(PR_SET_TIMERSLACK, 1UL, 0UL, 0UL, 0UL); /* wake within 1 ns of the deadline, not 50 us */
    if (getenv("CPSMC_NODE_REALTIME")) { /* LoopSettings(realtime=True): preempt the rest */
        struct sched_param sp;
        sp.sched_priority = 10;
        realtime = sched_setscheduler(0, SCHED_FIFO, &sp) == 0;
    }
#endif
    if (n.signed_key) { /* OpenSSL fetches SHA-256 at its first use: before t0, not at step 0 */
        unsigned char tag[EVP_MAX_MD_SIZE], dummy[HEADER] = {0};
        unsigned int tag_length = 0;
        if (!HMAC(EVP_sha256(), n.key, (int)n.key_length, dummy, sizeof dummy, tag, &tag_length)) return 5;
    }
    printf("{\"event\":\"ready\"}\n");
    fflush(stdout);
    if (!fgets(line, sizeof line, stdin)) return 4; /* the orchestrator went away */
    t0_text = strchr(line, ':');
    if (!t0_text) return 4;
    n.t0 = strtoll(t0_text + 1, NULL, 10);
    n.deadline = n.t0 + ((int64_t)n.steps + 5) * n.period + 5000000000LL;
    if (strcmp(n.role, "controller") == 0)
        run_controller(&n, about);
    else if (strcmp(n.role, "actuator") == 0)
        run_actuator(&n, limits ? u_min : NULL, limits ? u_max : NULL);
    else if (strcmp(n.role, "plant") == 0)
        run_plant(&n, w);
    else
        run_relay(&n, n.role, target, strcmp(n.role, "sc") == 0 ? 0.05 : 0.45,
                  strcmp(n.role, "sc") == 0 ? 0.25 : 0.7);
    return 0;
}
