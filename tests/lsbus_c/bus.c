/* A strict FMI-LS-BUS 1.0 CAN bus simulation FMU (FMI 3.0 co-simulation,
 * isBusSimulationFMU), a test instrument written from the standard's text. N_NODES
 * terminals Node1..NodeN (compile with -DN_NODES=n).
 *
 * Seen from the bus, terminal NodeK has NodeK.Rx_Data (what node K transmits; triggered
 * input clock NodeK.Rx_Clock), NodeK.Tx_Data (what node K receives) with the countdown
 * input clock NodeK.Tx_Clock: after fmi3UpdateDiscreteStates, fmi3GetIntervalDecimal
 * announces the next tick (fmi3IntervalChanged once per new announcement, then
 * fmi3IntervalUnchanged; fmi3IntervalNotYetKnown with nothing to hand over); the importer
 * sets the clock active at that time and reads NodeK.Tx_Data. NodeK.BusNotifications
 * (output, constant true, in NodeK's Configuration terminal): this bus sends Confirm and
 * Arbitration Lost.
 *
 * Behaviour, classic CAN:
 *   - Configuration: each node's CAN baud rate and arbitration-lost behaviour
 *     (BUFFER_AND_RETRANSMIT by default). Until every node has configured a baud rate,
 *     and while they disagree, the bus is silent: a frame that would start is dropped
 *     and a warning logged, nothing is delivered.
 *   - Frames: per node a FIFO; when the wire is free (3 bits of interframe space after the
 *     last end of frame) the queued frames contend, ERROR_ACTIVE before ERROR_PASSIVE,
 *     then the lowest id. The winner takes its exact bit time at the configured rate (SOF
 *     to the end of EOF, stuff bits counted over SOF..CRC); at its end of frame the
 *     sender gets Confirm and every other node the frame. A loser with DISCARD_AND_NOTIFY
 *     has that frame dropped and gets Arbitration Lost; with BUFFER_AND_RETRANSMIT it
 *     contends again when the wire is next free.
 *   - Frames that start at the current instant are settled in fmi3UpdateDiscreteStates,
 *     when every node's Rx_Data of the instant is in, so the order in which an importer
 *     hands them over does not matter.
 *   - Status: a BUS_OFF node's frames are dropped; no Confirm when every other node is
 *     BUS_OFF. Wakeup goes to every other node. A corrupt operation is answered with a
 *     Format Error carrying its bytes. Answers that are not the end of a frame (Format
 *     Error, Arbitration Lost, Wakeup) are handed over RESPONSE_DELAY_S after they arose,
 *     or with an earlier tick.
 *   - Remote frames go on the wire with DLC 0; CAN FD and CAN XL frames are dropped with
 *     a warning (classic CAN only). */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmu_core.h"
#include "lsbus_ops.h"

#ifndef N_NODES
#define N_NODES 2
#endif

const char MODEL_TOKEN[] = "{fmu-setm-test-lsbus-strict-can-bus}";

/* value references: time 0; node i (0-based) has 1 + 5 i .. 5 + 5 i; outputs after them */
#define VR_NODE(i, member) ((fmi3ValueReference)(1 + 5 * (i) + (member)))
enum { M_RX_DATA, M_RX_CLOCK, M_TX_DATA, M_TX_CLOCK, M_BUS_NOTIFICATIONS };
#define VR_OUT (1 + 5 * N_NODES)
enum {
    VR_FRAMES_DELIVERED = VR_OUT, VR_FRAMES_DROPPED, VR_ARBITRATION_LOST_SENT, VR_FORMAT_ERRORS_SENT,
    VR_WAKEUPS_SENT, VR_BAUD_RATE,
};

#define QUEUE_DEPTH 64
#define TIME_EPS_S 1e-9
#define RESPONSE_DELAY_S 1e-6
#define IFS_BITS 3

typedef struct {
    uint32_t id;
    int ide, rtr;
    uint16_t dl;
    uint8_t data[8];
    double arrival_s;
} Frame;

typedef struct {
    Frame queue[QUEUE_DEPTH];
    int head, count;
    uint32_t baud_bps;
    int arbitration_lost_behavior;
    int status;
    Buf rx;
    int rx_clock, rx_pending;
    Buf out;            /* operations for this node, handed over at its next Tx tick */
    double out_since_s;
    Buf given;          /* what this Event Mode handed over */
    int tx_clock;
    int changed;        /* the next fmi3GetIntervalDecimal says fmi3IntervalChanged */
} Port;

typedef struct {
    Port port[N_NODES];
    int busy, sender;
    Frame wire;
    double eof_s, idle_from_s;
    uint32_t wire_rate_bps;   /* the rate the frame on the wire started at */
    double announced_s;     /* NAN: nothing announced */
    int bus_notifications;
    int frames_delivered, frames_dropped, arbitration_lost_sent, format_errors_sent, wakeups_sent, baud_rate_bps;
} Bus;

#define P(field) offsetof(Bus, field)
static const ScalarVar OUTPUTS[] = {
    {VR_FRAMES_DELIVERED, VT_INT32, P(frames_delivered), SET_NEVER},
    {VR_FRAMES_DROPPED, VT_INT32, P(frames_dropped), SET_NEVER},
    {VR_ARBITRATION_LOST_SENT, VT_INT32, P(arbitration_lost_sent), SET_NEVER},
    {VR_FORMAT_ERRORS_SENT, VT_INT32, P(format_errors_sent), SET_NEVER},
    {VR_WAKEUPS_SENT, VT_INT32, P(wakeups_sent), SET_NEVER},
    {VR_BAUD_RATE, VT_INT32, P(baud_rate_bps), SET_NEVER},
};
static const ScalarVar BUS_NOTIFICATIONS = {0, VT_BOOLEAN, P(bus_notifications), SET_NEVER};

/* which port and member a terminal value reference is (-1: none) */
static int port_of(fmi3ValueReference vr, int member)
{
    if (vr < 1 || vr >= VR_OUT || (vr - 1) % 5 != (unsigned)member)
        return -1;
    return (int)((vr - 1) / 5);
}

const ScalarVar *model_scalar(fmi3ValueReference vr, VarType type)
{
    if (type == VT_BOOLEAN && port_of(vr, M_BUS_NOTIFICATIONS) >= 0)
        return &BUS_NOTIFICATIONS;
    return scalar_in(OUTPUTS, sizeof OUTPUTS / sizeof OUTPUTS[0], vr, type);
}

void *model_new(Core *c)
{
    (void)c;
    Bus *b = calloc(1, sizeof *b);
    if (!b)
        return NULL;
    for (int i = 0; i < N_NODES; i++) {
        b->port[i].arbitration_lost_behavior = BUFFER_AND_RETRANSMIT;
        b->port[i].status = STATUS_ERROR_ACTIVE;
    }
    b->announced_s = NAN;
    b->bus_notifications = 1;
    return b;
}

void model_free(Core *c)
{
    Bus *b = c->model;
    if (!b)
        return;
    for (int i = 0; i < N_NODES; i++) {
        buf_free(&b->port[i].rx);
        buf_free(&b->port[i].out);
        buf_free(&b->port[i].given);
    }
    free(b);
    c->model = NULL;
}

/* ---- the frame on the wire ---------------------------------------------------------- */

/* bits from SOF to the end of EOF: the stuffed region SOF..CRC (a stuff bit after five
 * equal bits, counting towards the next run, also after the last CRC bit), then CRC
 * delimiter, ACK slot, ACK delimiter and 7 bits of EOF, never stuffed */
static int bits_to_eof(const Frame *f)
{
    uint8_t bits[160];
    int n = 0;
#define PUSH(value, width) \
    for (int k_ = (width) - 1; k_ >= 0; k_--) bits[n++] = (uint8_t)(((uint32_t)(value) >> k_) & 1u)
    int dlc = f->rtr ? 0 : f->dl;
    PUSH(0, 1);                                  /* SOF */
    if (f->ide) {
        PUSH(f->id >> 18, 11);
        PUSH(1, 1);                              /* SRR */
        PUSH(1, 1);                              /* IDE */
        PUSH(f->id & 0x3FFFFu, 18);
        PUSH(f->rtr, 1);
        PUSH(0, 2);                              /* r1, r0 */
    } else {
        PUSH(f->id & 0x7FFu, 11);
        PUSH(f->rtr, 1);
        PUSH(0, 2);                              /* IDE, r0 */
    }
    PUSH(dlc, 4);
    for (int i = 0; i < dlc; i++)
        PUSH(f->data[i], 8);
    uint32_t crc = 0;                            /* CRC-15, x^15+x^14+x^10+x^8+x^7+x^4+x^3+1 */
    for (int i = 0; i < n; i++) {
        uint32_t feedback = ((crc >> 14) ^ bits[i]) & 1u;
        crc = (crc << 1) & 0x7FFFu;
        if (feedback)
            crc ^= 0x4599u;
    }
    PUSH(crc, 15);
#undef PUSH
    int stuff = 0, run = 0, last = -1;
    for (int i = 0; i < n; i++) {
        if (bits[i] == last) {
            run++;
        } else {
            last = bits[i];
            run = 1;
        }
        if (run == 5) {          /* the stuff bit is the complement and starts the next run */
            stuff++;
            last = !last;
            run = 1;
        }
    }
    return n + stuff + 1 + 1 + 1 + 7;
}

/* the rate every node configured, 0 when one has not (or they differ); *why says which */
static uint32_t bus_rate(const Bus *b, char *why, size_t cap)
{
    uint32_t rate = 0;
    for (int i = 0; i < N_NODES; i++) {
        uint32_t r = b->port[i].baud_bps;
        if (!r) {
            snprintf(why, cap, "Not all nodes have configured a baud rate (Node%d has not)", i + 1);
            return 0;
        }
        if (rate && r != rate) {
            snprintf(why, cap, "Nodes configured differing baud rates (%u and %u bit/s)", rate, r);
            return 0;
        }
        rate = r;
    }
    return rate;
}

static Frame *head(Port *p) { return p->count ? &p->queue[p->head] : NULL; }

static Frame pop(Port *p)
{
    Frame f = p->queue[p->head];
    p->head = (p->head + 1) % QUEUE_DEPTH;
    p->count--;
    return f;
}

static void put_out(Core *c, Port *p)
{
    if (p->out.len == 0)
        p->out_since_s = c->time_s;
}

/* the contender that wins at `start`: ERROR_ACTIVE before ERROR_PASSIVE, then the lowest id */
static int winner_at(Bus *b, double start_s)
{
    int best = -1;
    for (int i = 0; i < N_NODES; i++) {
        Frame *f = head(&b->port[i]);
        if (!f || f->arrival_s > start_s + TIME_EPS_S)
            continue;
        if (best < 0)
            best = i;
        else {
            int pi = b->port[i].status == STATUS_ERROR_PASSIVE, pb = b->port[best].status == STATUS_ERROR_PASSIVE;
            if (pi < pb || (pi == pb && f->id < head(&b->port[best])->id))
                best = i;
        }
    }
    return best;
}

static double earliest_arrival(Bus *b)
{
    double t = INFINITY;
    for (int i = 0; i < N_NODES; i++) {
        Frame *f = head(&b->port[i]);
        if (f && f->arrival_s < t)
            t = f->arrival_s;
    }
    return t;
}

static void deliver(Core *c, Bus *b)
{
    const Frame *f = &b->wire;
    int others_off = N_NODES > 1;
    for (int i = 0; i < N_NODES; i++)
        if (i != b->sender && b->port[i].status != STATUS_BUS_OFF)
            others_off = 0;
    for (int i = 0; i < N_NODES; i++) {
        Port *p = &b->port[i];
        put_out(c, p);
        if (i != b->sender)
            op_can_transmit(&p->out, f->id, f->ide, f->rtr, f->data, f->rtr ? 0 : f->dl);
        else if (!others_off)
            op_id_only(&p->out, OP_CONFIRM, f->id);
        else
            core_log(c, fmi3OK, "logEvents", "t=%.17g: frame 0x%X of Node%d not confirmed: every other node is BUS_OFF",
                     c->time_s, f->id, i + 1);
    }
    b->frames_delivered++;
}

/* Run the wire up to now. Frames that start exactly now start only when `settle` (in
 * fmi3UpdateDiscreteStates): another node's frame of this instant may still come. */
static void advance(Core *c, Bus *b, int settle)
{
    double now = c->time_s;
    for (;;) {
        if (b->busy) {
            if (b->eof_s > now + TIME_EPS_S)
                return;
            deliver(c, b);
            b->busy = 0;
            b->idle_from_s = b->eof_s + IFS_BITS / (double)b->wire_rate_bps;
            continue;
        }
        double first = earliest_arrival(b);
        if (isinf(first))
            return;
        double start = first > b->idle_from_s ? first : b->idle_from_s;
        if (start > now + TIME_EPS_S || (!settle && start > now - TIME_EPS_S))
            return;
        char why[128];
        uint32_t rate = bus_rate(b, why, sizeof why);
        if (!rate) {
            for (int i = 0; i < N_NODES; i++) {
                Port *p = &b->port[i];
                while (p->count) {
                    Frame f = pop(p);
                    b->frames_dropped++;
                    core_log(c, fmi3Warning, "logStatusWarning",
                             "t=%.17g: %s: bus communication is disabled, frame 0x%X of Node%d dropped", now, why,
                             f.id, i + 1);
                }
            }
            return;
        }
        int w = winner_at(b, start);
        for (int i = 0; i < N_NODES; i++) {
            Port *p = &b->port[i];
            Frame *f = head(p);
            if (i == w || !f || f->arrival_s > start + TIME_EPS_S ||
                p->arbitration_lost_behavior != DISCARD_AND_NOTIFY)
                continue;
            Frame lost = pop(p);
            put_out(c, p);
            op_id_only(&p->out, OP_ARBITRATION_LOST, lost.id);
            b->arbitration_lost_sent++;
            core_log(c, fmi3OK, "logEvents", "t=%.17g: frame 0x%X of Node%d lost arbitration to 0x%X: discarded",
                     now, lost.id, i + 1, head(&b->port[w])->id);
        }
        b->wire = pop(&b->port[w]);
        b->sender = w;
        b->busy = 1;
        b->wire_rate_bps = rate;
        b->eof_s = start + bits_to_eof(&b->wire) / (double)rate;
    }
}

/* when the next tick is due: the end of the frame on the wire (or of the one that would
 * start next), or an answer waiting; NAN: nothing */
static double next_tick(Core *c, Bus *b)
{
    double next = NAN;
    if (b->busy) {
        next = b->eof_s;
    } else {
        double first = earliest_arrival(b);
        char why[128];
        uint32_t rate = bus_rate(b, why, sizeof why);
        if (!isinf(first) && rate) {
            double start = first > b->idle_from_s ? first : b->idle_from_s;
            if (start < c->time_s)
                start = c->time_s;
            int w = winner_at(b, start);
            next = start + bits_to_eof(head(&b->port[w])) / (double)rate;
        }
    }
    for (int i = 0; i < N_NODES; i++) {
        Port *p = &b->port[i];
        if (p->out.len) {
            double t = p->out_since_s + RESPONSE_DELAY_S;
            if (isnan(next) || t < next)
                next = t;
        }
    }
    return next;
}

/* ---- operations from the nodes -------------------------------------------------------- */

static void take_rx(Core *c, Bus *b, int i)
{
    Port *p = &b->port[i];
    double now = c->time_s;
    size_t pos = 0;
    Op op;
    const char *why;
    int r;
    while ((r = lsbus_next(p->rx.data, p->rx.len, &pos, &op, &why)) != 0) {
        const uint8_t *a = op.bytes + OP_HEADER_BYTES;
        if (r > 0 && op.op_code == OP_CAN_TRANSMIT && get_u16(a + 6) > 8) {
            r = -1;
            why = "CAN Transmit: more than 8 data bytes";
        }
        if (r < 0) {
            put_out(c, p);
            op_format_error(&p->out, op.bytes, op.length);
            b->format_errors_sent++;
            core_log(c, fmi3Warning, "logStatusWarning", "t=%.17g: Node%d sent a corrupt operation (%s): "
                     "answered with a Format Error", now, i + 1, why);
            continue;
        }
        switch (op.op_code) {
        case OP_CAN_TRANSMIT: {
            if (p->status == STATUS_BUS_OFF || p->count == QUEUE_DEPTH) {
                b->frames_dropped++;
                core_log(c, fmi3Warning, "logStatusWarning", "t=%.17g: frame 0x%X of Node%d dropped: %s", now,
                         get_u32(a), i + 1, p->count == QUEUE_DEPTH ? "its queue is full" : "it is BUS_OFF");
                break;
            }
            Frame *f = &p->queue[(p->head + p->count) % QUEUE_DEPTH];
            memset(f, 0, sizeof *f);
            f->id = get_u32(a);
            f->ide = a[4] != 0;
            f->rtr = a[5] != 0;
            f->dl = f->rtr ? 0 : get_u16(a + 6);
            memcpy(f->data, a + 8, f->dl);
            f->arrival_s = now;
            p->count++;
            break;
        }
        case OP_CAN_FD_TRANSMIT:
        case OP_CAN_XL_TRANSMIT:
            b->frames_dropped++;
            core_log(c, fmi3Warning, "logStatusWarning", "t=%.17g: Node%d sent a CAN %s frame: this bus simulates "
                     "classic CAN only, dropped", now, i + 1, op.op_code == OP_CAN_FD_TRANSMIT ? "FD" : "XL");
            break;
        case OP_CONFIGURATION:
            if (a[0] == CFG_CAN_BAUDRATE) {
                p->baud_bps = get_u32(a + 1);
                core_log(c, fmi3OK, "logEvents", "Node%d configured %u bit/s", i + 1, p->baud_bps);
            } else if (a[0] == CFG_ARBITRATION_LOST_BEHAVIOR) {
                p->arbitration_lost_behavior = a[1];
            }   /* FD and XL rates: no FD or XL frame goes on this bus */
            break;
        case OP_STATUS:
            p->status = a[0];
            if (p->status == STATUS_BUS_OFF)
                while (p->count) {
                    pop(p);
                    b->frames_dropped++;
                }
            break;
        case OP_WAKEUP:
            for (int j = 0; j < N_NODES; j++)
                if (j != i) {
                    put_out(c, &b->port[j]);
                    op_wakeup(&b->port[j].out);
                }
            b->wakeups_sent++;
            break;
        default:   /* Confirm, Arbitration Lost, Bus Error, Format Error from a node: nothing to do */
            break;
        }
    }
    p->rx.len = 0;
    p->rx_pending = 0;
}

static void evaluate(Core *c, Bus *b, int settle)
{
    for (int i = 0; i < N_NODES; i++)
        if (b->port[i].rx_pending)
            take_rx(c, b, i);
    advance(c, b, settle);
}

/* ---- the FMI hooks ---------------------------------------------------------------- */

fmi3Status model_exit_init(Core *c)
{
    (void)c;
    return fmi3OK;
}

fmi3Status model_do_step(Core *c, double t_s, double h_s, fmi3Boolean *event_needed)
{
    Bus *b = c->model;
    double end = t_s + h_s;
    if (!isnan(b->announced_s) && end > b->announced_s + TIME_EPS_S)
        core_log(c, fmi3Warning, "logStatusWarning", "fmi3DoStep to t=%.17g passes the announced Tx tick at "
                 "t=%.17g: what is due then is handed over late", end, b->announced_s);
    c->time_s = end;
    *event_needed = !isnan(b->announced_s) && b->announced_s <= end + TIME_EPS_S;
    return fmi3OK;
}

fmi3Status model_update_discrete(Core *c)
{
    Bus *b = c->model;
    int ticked = 0;
    char why[128];
    evaluate(c, b, 1);
    b->baud_rate_bps = (int)bus_rate(b, why, sizeof why);
    for (int i = 0; i < N_NODES; i++)
        ticked |= b->port[i].tx_clock;
    double next = next_tick(c, b);
    /* a tick uses its announcement up: the next one is new even at the same time */
    int same = (isnan(next) && isnan(b->announced_s)) || next == b->announced_s;
    if (ticked || !same) {
        b->announced_s = next;
        for (int i = 0; i < N_NODES; i++)
            b->port[i].changed = !isnan(next);
    }
    return fmi3OK;
}

fmi3Status model_enter_step(Core *c)
{
    Bus *b = c->model;
    for (int i = 0; i < N_NODES; i++) {
        Port *p = &b->port[i];
        if (p->rx_pending)
            core_log(c, fmi3Warning, "logStatusWarning", "Node%d.Rx_Data set but fmi3UpdateDiscreteStates not "
                     "called: taken now", i + 1);
        p->given.len = 0;
        p->tx_clock = 0;
        p->rx_clock = 0;
    }
    evaluate(c, b, 1);
    return fmi3OK;
}

fmi3Status model_get_binary(Core *c, fmi3ValueReference vr, const fmi3Byte **value, size_t *size)
{
    Bus *b = c->model;
    int i = port_of(vr, M_TX_DATA);
    if (i < 0)
        return core_error(c, "fmi3GetBinary: value reference %u is no NodeK.Tx_Data", (unsigned)vr);
    Port *p = &b->port[i];
    if (c->mode == MODE_EVENT && p->tx_clock) {
        evaluate(c, b, 0);
        if (p->out.len) {
            uint8_t *dst = buf_grow(&p->given, p->out.len);
            if (!dst)
                return fmi3Fatal;
            memcpy(dst, p->out.data, p->out.len);
            p->out.len = 0;
        }
    }
    *value = p->given.data;
    *size = p->given.len;
    return fmi3OK;
}

fmi3Status model_set_binary(Core *c, fmi3ValueReference vr, const fmi3Byte *value, size_t size)
{
    Bus *b = c->model;
    int i = port_of(vr, M_RX_DATA);
    if (i < 0)
        return core_error(c, "fmi3SetBinary: value reference %u is no NodeK.Rx_Data", (unsigned)vr);
    Port *p = &b->port[i];
    if (c->mode != MODE_EVENT || !p->rx_clock)
        return core_error(c, "Node%d.Rx_Data can only be set in Event Mode with Node%d.Rx_Clock active", i + 1,
                          i + 1);
    if (p->rx_pending) {
        uint8_t *dst = buf_grow(&p->rx, size);
        if (dst && size)
            memcpy(dst, value, size);
    } else {
        buf_set(&p->rx, value, size);
    }
    p->rx_pending = 1;
    return fmi3OK;
}

fmi3Status model_get_clock(Core *c, fmi3ValueReference vr, fmi3Clock *value)
{
    (void)value;
    return core_error(c, "fmi3GetClock: value reference %u: this FMU's clocks are all inputs", (unsigned)vr);
}

fmi3Status model_set_clock(Core *c, fmi3ValueReference vr, fmi3Clock value)
{
    Bus *b = c->model;
    int i = port_of(vr, M_RX_CLOCK);
    if (i >= 0) {
        b->port[i].rx_clock = value ? 1 : 0;
        return fmi3OK;
    }
    i = port_of(vr, M_TX_CLOCK);
    if (i < 0)
        return core_error(c, "fmi3SetClock: value reference %u is no clock of this FMU", (unsigned)vr);
    if (value && (isnan(b->announced_s) || fabs(c->time_s - b->announced_s) > TIME_EPS_S))
        core_log(c, fmi3Warning, "logStatusWarning", "Node%d.Tx_Clock set at t=%.17g, not at its announced tick "
                 "(%.17g)", i + 1, c->time_s, b->announced_s);
    if (value)
        b->port[i].given.len = 0;   /* a new tick hands over what is new */
    b->port[i].tx_clock = value ? 1 : 0;
    return fmi3OK;
}

fmi3Status model_get_interval(Core *c, fmi3ValueReference vr, double *interval_s, fmi3IntervalQualifier *q)
{
    Bus *b = c->model;
    int i = port_of(vr, M_TX_CLOCK);
    if (i < 0)
        return core_error(c, "fmi3GetIntervalDecimal: value reference %u is no NodeK.Tx_Clock", (unsigned)vr);
    if (isnan(b->announced_s)) {
        *interval_s = 0.0;
        *q = fmi3IntervalNotYetKnown;
        return fmi3OK;
    }
    *interval_s = b->announced_s - c->time_s;
    *q = b->port[i].changed ? fmi3IntervalChanged : fmi3IntervalUnchanged;
    b->port[i].changed = 0;
    return fmi3OK;
}

void model_terminate(Core *c)
{
    (void)c;
}
