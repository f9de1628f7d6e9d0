/* A remote planner for sumo-bridge in C: constant speed, following the nearest route lane.
 *
 * It speaks the remote planner wire format, version 1 (docs/remote_planner.md): 4-byte big-endian length +
 * one MessagePack map per message, arrays as {dtype, shape, data}. Everything it needs is in this file: a
 * MessagePack reader into a small tree and a writer, with no library beside libc.
 *
 *   cc -O2 -o lane_follow examples/remote_planner/lane_follow.c -lm
 *   ./lane_follow --port 5001            (--port 0: a free port; prints "listening on HOST:PORT")
 *   sumo-bridge run --planner remote://127.0.0.1:5001
 *
 * One process per connection (fork), so concurrent runs - several batch workers - never share state.
 * The plan: 8 s at the run's dt, at the ego's current speed, steering onto the centreline of the nearest
 * route lane segment whose direction is within 45 degrees of the way the plan heads (route_lanes rows, ego
 * frame). It never brakes: a baseline to be stress-tested, not a safe driver.
 */
#include <arpa/inet.h>
#include <math.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

#define MAX_FRAME (256u << 20)
#define HORIZON_S 8.0

/* ---- MessagePack reading: a tree of nodes over the frame's bytes ---------------------------------------- */

enum { NIL, BOOL, NUM, STR, BIN, ARR, MAP };

typedef struct Node {
    int kind;
    double num;
    const uint8_t *ptr; /* STR, BIN */
    uint32_t len;       /* STR, BIN: bytes; ARR: items; MAP: pairs */
    struct Node *kids;  /* ARR: len items; MAP: 2 * len, key then value */
} Node;

typedef struct { const uint8_t *p, *end; int bad; } Reader;

static uint64_t be(Reader *r, int n) {
    uint64_t v = 0;
    if (r->end - r->p < n) { r->bad = 1; return 0; }
    for (int i = 0; i < n; i++) v = (v << 8) | *r->p++;
    return v;
}

static void parse(Reader *r, Node *out, int depth);

static void parse_items(Reader *r, Node *out, int kind, uint32_t n, int depth) {
    uint32_t count = kind == MAP ? 2 * n : n;
    out->kind = kind, out->len = n;
    if ((uint64_t)count > (uint64_t)(r->end - r->p)) { r->bad = 1; out->kids = NULL; out->len = 0; return; }
    out->kids = calloc(count ? count : 1, sizeof(Node));
    for (uint32_t i = 0; i < count && !r->bad; i++) parse(r, &out->kids[i], depth + 1);
}

static void parse_bytes(Reader *r, Node *out, int kind, uint32_t n) {
    out->kind = kind, out->len = n, out->ptr = r->p;
    if ((uint64_t)(r->end - r->p) < n) { r->bad = 1; return; }
    r->p += n;
}

static void parse(Reader *r, Node *out, int depth) {
    memset(out, 0, sizeof *out);
    if (depth > 32 || r->p >= r->end) { r->bad = 1; return; }
    uint8_t b = *r->p++;
    union { uint32_t u; float f; } f32;
    union { uint64_t u; double d; } f64;
    if (b <= 0x7f) { out->kind = NUM; out->num = b; }
    else if (b >= 0xe0) { out->kind = NUM; out->num = (int8_t)b; }
    else if ((b & 0xf0) == 0x80) parse_items(r, out, MAP, b & 0x0f, depth);
    else if ((b & 0xf0) == 0x90) parse_items(r, out, ARR, b & 0x0f, depth);
    else if ((b & 0xe0) == 0xa0) parse_bytes(r, out, STR, b & 0x1f);
    else switch (b) {
        case 0xc0: out->kind = NIL; break;
        case 0xc2: case 0xc3: out->kind = BOOL; out->num = b == 0xc3; break;
        case 0xc4: parse_bytes(r, out, BIN, (uint32_t)be(r, 1)); break;
        case 0xc5: parse_bytes(r, out, BIN, (uint32_t)be(r, 2)); break;
        case 0xc6: parse_bytes(r, out, BIN, (uint32_t)be(r, 4)); break;
        case 0xca: f32.u = (uint32_t)be(r, 4); out->kind = NUM; out->num = f32.f; break;
        case 0xcb: f64.u = be(r, 8); out->kind = NUM; out->num = f64.d; break;
        case 0xcc: out->kind = NUM; out->num = (double)be(r, 1); break;
        case 0xcd: out->kind = NUM; out->num = (double)be(r, 2); break;
        case 0xce: out->kind = NUM; out->num = (double)be(r, 4); break;
        case 0xcf: out->kind = NUM; out->num = (double)be(r, 8); break;
        case 0xd0: out->kind = NUM; out->num = (int8_t)be(r, 1); break;
        case 0xd1: out->kind = NUM; out->num = (int16_t)be(r, 2); break;
        case 0xd2: out->kind = NUM; out->num = (int32_t)be(r, 4); break;
        case 0xd3: out->kind = NUM; out->num = (double)(int64_t)be(r, 8); break;
        case 0xd9: parse_bytes(r, out, STR, (uint32_t)be(r, 1)); break;
        case 0xda: parse_bytes(r, out, STR, (uint32_t)be(r, 2)); break;
        case 0xdb: parse_bytes(r, out, STR, (uint32_t)be(r, 4)); break;
        case 0xdc: parse_items(r, out, ARR, (uint32_t)be(r, 2), depth); break;
        case 0xdd: parse_items(r, out, ARR, (uint32_t)be(r, 4), depth); break;
        case 0xde: parse_items(r, out, MAP, (uint32_t)be(r, 2), depth); break;
        case 0xdf: parse_items(r, out, MAP, (uint32_t)be(r, 4), depth); break;
        default: r->bad = 1; /* ext types: not part of the protocol */
    }
}

static void release(Node *n) {
    if (n->kind == ARR || n->kind == MAP) {
        uint32_t count = n->kind == MAP ? 2 * n->len : n->len;
        for (uint32_t i = 0; i < count && n->kids; i++) release(&n->kids[i]);
        free(n->kids);
    }
}

static const Node *get(const Node *map, const char *key) {
    if (!map || map->kind != MAP) return NULL;
    size_t k = strlen(key);
    for (uint32_t i = 0; i < map->len; i++) {
        const Node *name = &map->kids[2 * i];
        if (name->kind == STR && name->len == k && memcmp(name->ptr, key, k) == 0) return &map->kids[2 * i + 1];
    }
    return NULL;
}

static int is_str(const Node *n, const char *s) {
    return n && n->kind == STR && n->len == strlen(s) && memcmp(n->ptr, s, n->len) == 0;
}

/* A float64 array object: a copy of its data (the caller frees it) and its element count, or NULL. */
static double *f64_array(const Node *obj, size_t *count, uint32_t *shape, int max_dims, int *dims) {
    const Node *dtype = get(obj, "dtype"), *sh = get(obj, "shape"), *data = get(obj, "data");
    if (!is_str(dtype, "float64") || !sh || sh->kind != ARR || !data || data->kind != BIN) return NULL;
    size_t n = 1;
    for (uint32_t i = 0; i < sh->len; i++) {
        n *= (size_t)sh->kids[i].num;
        if ((int)i < max_dims) shape[i] = (uint32_t)sh->kids[i].num;
    }
    if (dims) *dims = (int)sh->len;
    if (n * 8 != data->len) return NULL;
    *count = n;
    double *copy = malloc(n ? data->len : 8); /* aligned; little-endian float64 is x86's and ARM's own layout */
    memcpy(copy, data->ptr, data->len);
    return copy;
}

static const uint8_t *bool_array(const Node *obj, size_t *count) {
    const Node *dtype = get(obj, "dtype"), *data = get(obj, "data");
    if (!is_str(dtype, "bool") || !data || data->kind != BIN) return NULL;
    *count = data->len;
    return data->ptr;
}

/* ---- MessagePack writing ------------------------------------------------------------------------------ */

typedef struct { uint8_t *buf; size_t len, cap; } Writer;

static void put(Writer *w, const void *p, size_t n) {
    if (w->len + n > w->cap) {
        w->cap = (w->len + n) * 2 + 64;
        w->buf = realloc(w->buf, w->cap);
    }
    memcpy(w->buf + w->len, p, n);
    w->len += n;
}

static void put_be(Writer *w, uint8_t tag, uint64_t v, int n) {
    uint8_t b[9];
    b[0] = tag;
    for (int i = 0; i < n; i++) b[1 + i] = (uint8_t)(v >> (8 * (n - 1 - i)));
    put(w, b, 1 + n);
}

static void w_map(Writer *w, uint32_t n) { if (n < 16) { uint8_t b = 0x80 | n; put(w, &b, 1); } else put_be(w, 0xde, n, 2); }
static void w_arr(Writer *w, uint32_t n) { if (n < 16) { uint8_t b = 0x90 | n; put(w, &b, 1); } else put_be(w, 0xdc, n, 2); }
static void w_uint(Writer *w, uint32_t v) { if (v < 128) { uint8_t b = (uint8_t)v; put(w, &b, 1); } else put_be(w, 0xce, v, 4); }
static void w_nil(Writer *w) { uint8_t b = 0xc0; put(w, &b, 1); }

static void w_str(Writer *w, const char *s) {
    size_t n = strlen(s);
    if (n < 32) { uint8_t b = 0xa0 | (uint8_t)n; put(w, &b, 1); } else put_be(w, 0xd9, n, 1);
    put(w, s, n);
}

static void w_f64_array(Writer *w, const double *v, uint32_t n) {
    w_map(w, 3);
    w_str(w, "dtype"); w_str(w, "float64");
    w_str(w, "shape"); w_arr(w, 1); w_uint(w, n);
    w_str(w, "data"); put_be(w, 0xc6, (uint64_t)n * 8, 4); put(w, v, (size_t)n * 8);
}

/* ---- frames ------------------------------------------------------------------------------------------- */

static int read_all(int fd, uint8_t *p, size_t n) {
    while (n) {
        ssize_t k = read(fd, p, n);
        if (k <= 0) return -1;
        p += k, n -= (size_t)k;
    }
    return 0;
}

static int send_frame(int fd, Writer *w) {
    uint8_t head[4] = {(uint8_t)(w->len >> 24), (uint8_t)(w->len >> 16), (uint8_t)(w->len >> 8), (uint8_t)w->len};
    const uint8_t *parts[2] = {head, w->buf};
    size_t sizes[2] = {4, w->len};
    for (int i = 0; i < 2; i++) {
        size_t off = 0;
        while (off < sizes[i]) {
            ssize_t k = write(fd, parts[i] + off, sizes[i] - off);
            if (k <= 0) return -1;
            off += (size_t)k;
        }
    }
    w->len = 0;
    return 0;
}

static void error_message(Writer *w, const char *text) {
    w_map(w, 2);
    w_str(w, "type"); w_str(w, "error");
    w_str(w, "message"); w_str(w, text);
}

/* ---- the planner -------------------------------------------------------------------------------------- */

static double dt = 0.1;

/* Nearest route-lane point to (px, py) whose direction is within 45 degrees of `heading`: its lane heading
 * and the signed lateral offset of the point from it (left positive). Returns 0 where none is near. */
static int nearest_lane(const double *lanes, const uint8_t *mask, uint32_t rows, uint32_t points, double px,
                        double py, double heading, double *lane_heading, double *offset) {
    double best = 1e18;
    int found = 0;
    for (uint32_t r = 0; r < rows; r++) {
        if (!mask[r]) continue;
        for (uint32_t k = 0; k < points; k++) {
            const double *f = lanes + ((size_t)r * points + k) * 12; /* x, y, dx, dy, ... */
            double norm = hypot(f[2], f[3]);
            if (norm < 1e-9) continue;
            double h = atan2(f[3], f[2]);
            if (cos(h - heading) < 0.7071) continue;
            double d = hypot(f[0] - px, f[1] - py);
            if (d < best) {
                best = d, found = 1;
                *lane_heading = h;
                *offset = (-(px - f[0]) * f[3] + (py - f[1]) * f[2]) / norm;
            }
        }
    }
    return found && best < 10.0;
}

static int plan(const Node *msg, Writer *w) {
    const Node *obs = get(msg, "observation");
    size_t n_ego = 0, n_lanes = 0, n_mask = 0;
    uint32_t shape[3] = {0, 0, 0};
    int dims = 0;
    uint32_t ego_shape[3];
    double *ego = f64_array(get(obs, "ego_state"), &n_ego, ego_shape, 3, NULL);
    double *lanes = f64_array(get(obs, "route_lanes"), &n_lanes, shape, 3, &dims);
    const uint8_t *mask = bool_array(get(obs, "route_mask"), &n_mask);
    if (!ego || n_ego < 1 || !lanes || dims != 3 || shape[2] != 12 || !mask || n_mask != shape[0]) {
        error_message(w, "observation: needs ego_state, route_lanes [R, P, 12] and route_mask [R]");
        free(ego), free(lanes);
        return 0;
    }
    uint32_t steps = (uint32_t)lround(HORIZON_S / dt) + 1;
    double *t = malloc(5 * sizeof(double) * steps), *x = t + steps, *y = x + steps, *h = y + steps, *v = h + steps;
    double speed = ego[0] > 0 ? ego[0] : 0, px = 0, py = 0, heading = 0;
    double look = speed * 1.5 > 5.0 ? speed * 1.5 : 5.0; /* m ahead where the path rejoins the centreline */
    for (uint32_t i = 0; i < steps; i++) {
        t[i] = i * dt, x[i] = px, y[i] = py, v[i] = speed;
        double lane_h, off;
        if (nearest_lane(lanes, mask, shape[0], shape[1], px, py, heading, &lane_h, &off))
            heading = lane_h - atan2(off, look);
        h[i] = heading;
        px += speed * dt * cos(heading), py += speed * dt * sin(heading);
    }
    h[0] = steps > 1 ? h[1] : 0;
    free(ego), free(lanes);
    w_map(w, 2);
    w_str(w, "type"); w_str(w, "trajectory");
    w_str(w, "trajectory"); w_map(w, 6);
    w_str(w, "frame"); w_str(w, "ego");
    w_str(w, "t"); w_f64_array(w, t, steps);
    w_str(w, "x"); w_f64_array(w, x, steps);
    w_str(w, "y"); w_f64_array(w, y, steps);
    w_str(w, "heading"); w_f64_array(w, h, steps);
    w_str(w, "speed"); w_f64_array(w, v, steps);
    free(t);
    return 0;
}

static void hello(Writer *w) {
    w_map(w, 4);
    w_str(w, "type"); w_str(w, "hello");
    w_str(w, "protocol"); w_str(w, "sumo-bridge-planner");
    w_str(w, "version"); w_uint(w, 1);
    w_str(w, "planner"); w_str(w, "c-lane-follow");
}

/* One connection: hello, then reset / plan until the bridge closes it. */
static void serve(int fd) {
    Writer w = {0};
    uint8_t head[4];
    int greeted = 0;
    while (read_all(fd, head, 4) == 0) {
        uint32_t n = (uint32_t)head[0] << 24 | (uint32_t)head[1] << 16 | (uint32_t)head[2] << 8 | head[3];
        if (n > MAX_FRAME) break;
        uint8_t *body = malloc(n ? n : 1);
        if (read_all(fd, body, n) != 0) { free(body); break; }
        Reader r = {body, body + n, 0};
        Node msg;
        parse(&r, &msg, 0);
        const Node *type = get(&msg, "type");
        int stop = 0;
        if (r.bad || !type || type->kind != STR) {
            error_message(&w, "a frame that is not a MessagePack map with a type");
            stop = 1;
        } else if (is_str(type, "hello")) {
            const Node *version = get(&msg, "version");
            if (!is_str(get(&msg, "protocol"), "sumo-bridge-planner") || !version || version->num != 1) {
                error_message(&w, "this server speaks sumo-bridge-planner version 1");
                stop = 1;
            } else {
                hello(&w);
                greeted = 1;
            }
        } else if (!greeted) {
            error_message(&w, "hello first");
            stop = 1;
        } else if (is_str(type, "reset")) {
            const Node *step = get(get(&msg, "context"), "dt");
            dt = step && step->kind == NUM && step->num > 0 ? step->num : 0.1;
            w_map(&w, 2);
            w_str(&w, "type"); w_str(&w, "ready");
            w_str(&w, "observation_config"); w_nil(&w);
        } else if (is_str(type, "plan")) {
            plan(&msg, &w);
        } else {
            error_message(&w, "unknown message type");
        }
        release(&msg);
        free(body);
        if (send_frame(fd, &w) != 0 || stop) break;
    }
    free(w.buf);
    close(fd);
}

int main(int argc, char **argv) {
    int port = 5001;
    const char *host = "127.0.0.1";
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--port") && i + 1 < argc) port = atoi(argv[++i]);
        else if (!strcmp(argv[i], "--host") && i + 1 < argc) host = argv[++i];
        else { fprintf(stderr, "usage: %s [--port N] [--host ADDR]\n", argv[0]); return 2; }
    }
    signal(SIGCHLD, SIG_IGN); /* connection processes are reaped by the kernel */
    signal(SIGPIPE, SIG_IGN);
    int srv = socket(AF_INET, SOCK_STREAM, 0), one = 1;
    setsockopt(srv, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    struct sockaddr_in addr = {0};
    addr.sin_family = AF_INET;
    addr.sin_port = htons((uint16_t)port);
    if (inet_pton(AF_INET, host, &addr.sin_addr) != 1) { fprintf(stderr, "lane_follow: bad --host %s\n", host); return 2; }
    if (port < 0 || port > 65535 || bind(srv, (struct sockaddr *)&addr, sizeof addr) != 0 || listen(srv, 64) != 0) {
        perror("lane_follow: cannot listen");
        return 2;
    }
    socklen_t len = sizeof addr;
    getsockname(srv, (struct sockaddr *)&addr, &len);
    printf("listening on %s:%d\n", host, ntohs(addr.sin_port));
    fflush(stdout);
    for (;;) {
        int fd = accept(srv, NULL, NULL);
        if (fd < 0) continue;
        setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
        pid_t pid = fork();
        if (pid == 0) { close(srv); serve(fd); _exit(0); }
        close(fd);
    }
}
