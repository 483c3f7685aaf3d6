/* A small FMI-LS-BUS 1.0 CAN node FMU (FMI 3.0 co-simulation), a test instrument written
 * from the standard's text.
 *
 * One network terminal CAN: CAN.Tx_Data with the triggered *output* clock CAN.Tx_Clock,
 * CAN.Rx_Data with the triggered input clock CAN.Rx_Clock, and in the nested Configuration
 * terminal the parameter CAN.BusNotifications.
 *
 * What it sends, always at a full return of fmi3DoStep (it never returns early: a
 * triggered Tx clock may only be set on a full return, network abstraction chapter) or
 * in the Event Mode that ends initialisation:
 *   - its Configuration, once, at the first such instant at or after config_time_s: the
 *     baud rate baud_rate_bps (none when 0) and the arbitration-lost behaviour
 *     arbitration_lost_behavior (1 BUFFER_AND_RETRANSMIT, 2 DISCARD_AND_NOTIFY, 0 none);
 *   - one CAN frame frame_id of frame_length bytes (byte 0 a sequence number, byte i
 *     0x11 * i) at first_frame_s and every frame_period_s after (frame_period_s <= 0: one
 *     frame; first_frame_s < 0: none; at most max_frames when > 0);
 *   - Status BUS_OFF at bus_off_time_s (and no frame after it), a Wakeup at wakeup_time_s,
 *     a corrupt operation at corrupt_time_s (corrupt_kind 1: unknown opCode 0x99; 2: a
 *     CAN Transmit whose data length, 6, does not fit its length, 4 data bytes).
 * A DoStep past fail_time_s returns fail_status (3 fmi3Error, 4 fmi3Fatal) instead.
 * A negative time means never. Tx_Data is handed over in the Event Mode that follows
 * (fmi3DoStep says eventHandlingNeeded; Tx_Clock reads active once).
 *
 * What it receives (Rx_Data set with Rx_Clock active, in Event Mode, taken in
 * fmi3UpdateDiscreteStates) is counted in its outputs and, when log_path is set, written
 * to that file one line per operation with the time it arrived:
 *   rx <t_s> transmit id=<id> ide=<0|1> rtr=<0|1> data=<hex>     (also fd_transmit)
 *   rx <t_s> confirm id=<id>   | arbitration_lost id=<id> | bus_error id=<id> code=.. flag=.. sender=..
 *   rx <t_s> format_error data=<hex> | wakeup | configuration | status | corrupt why=<text>
 * and what it sends as
 *   tx <t_s> transmit id=<id> ide=<0|1> rtr=0 data=<hex> | configuration kind=<k> value=<v>
 *   tx <t_s> status value=<v> | wakeup | corrupt kind=<k>
 * Times are printed with 17 significant digits: the exact doubles. */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmu_core.h"
#include "lsbus_ops.h"

const char MODEL_TOKEN[] = "{fmu-setm-test-lsbus-can-node}";

/* value references (the test helper writes the same into modelDescription.xml) */
enum {
    VR_RX_DATA = 1, VR_RX_CLOCK = 2, VR_TX_DATA = 3, VR_TX_CLOCK = 4, VR_BUS_NOTIFICATIONS = 5,
    VR_BAUD_RATE = 10, VR_ARBITRATION_LOST_BEHAVIOR, VR_CONFIG_TIME, VR_FRAME_ID, VR_FRAME_EXTENDED,
    VR_FRAME_LENGTH, VR_FRAME_PERIOD, VR_FIRST_FRAME, VR_MAX_FRAMES, VR_BUS_OFF_TIME, VR_WAKEUP_TIME,
    VR_CORRUPT_TIME, VR_CORRUPT_KIND, VR_LOG_PATH, VR_FAIL_TIME, VR_FAIL_STATUS,
    VR_TX_COUNT = 30, VR_RX_COUNT, VR_LAST_RX_TIME, VR_LAST_RX_ID, VR_CONFIRMS, VR_ARBITRATION_LOST,
    VR_FORMAT_ERRORS, VR_BUS_ERRORS, VR_WAKEUPS, VR_CORRUPT_RX, VR_LAST_CONFIRM_TIME,
};

/* full returns this close to a due time count as reaching it (the importer's sums) */
#define TIME_EPS_S 1e-9

typedef struct {
    /* parameters */
    int bus_notifications;
    int baud_rate_bps, arbitration_lost_behavior;
    double config_time_s;
    int frame_id, frame_extended, frame_length;
    double frame_period_s, first_frame_s;
    int max_frames;
    double bus_off_time_s, wakeup_time_s, corrupt_time_s;
    int corrupt_kind;
    char *log_path;
    double fail_time_s;
    int fail_status;
    /* outputs */
    int tx_count, rx_count, last_rx_id, confirms, arbitration_lost, format_errors, bus_errors, wakeups,
        corrupt_rx;
    double last_rx_time_s, last_confirm_time_s;
    /* state */
    int configured, bus_off, wakeup_sent, corrupt_sent;
    double next_frame_s;
    Buf tx;          /* operations waiting for the next hand-over */
    Buf tx_given;    /* what fmi3GetBinary handed out in this Event Mode */
    int tx_clock;
    Buf rx;
    int rx_clock, rx_pending;
    FILE *log;
} Node;

#define P(field) offsetof(Node, field)
static const ScalarVar SCALARS[] = {
    {VR_BUS_NOTIFICATIONS, VT_BOOLEAN, P(bus_notifications), SET_PARAMETER},
    {VR_BAUD_RATE, VT_INT32, P(baud_rate_bps), SET_PARAMETER},
    {VR_ARBITRATION_LOST_BEHAVIOR, VT_INT32, P(arbitration_lost_behavior), SET_PARAMETER},
    {VR_CONFIG_TIME, VT_FLOAT64, P(config_time_s), SET_PARAMETER},
    {VR_FRAME_ID, VT_INT32, P(frame_id), SET_PARAMETER},
    {VR_FRAME_EXTENDED, VT_BOOLEAN, P(frame_extended), SET_PARAMETER},
    {VR_FRAME_LENGTH, VT_INT32, P(frame_length), SET_PARAMETER},
    {VR_FRAME_PERIOD, VT_FLOAT64, P(frame_period_s), SET_PARAMETER},
    {VR_FIRST_FRAME, VT_FLOAT64, P(first_frame_s), SET_PARAMETER},
    {VR_MAX_FRAMES, VT_INT32, P(max_frames), SET_PARAMETER},
    {VR_BUS_OFF_TIME, VT_FLOAT64, P(bus_off_time_s), SET_PARAMETER},
    {VR_WAKEUP_TIME, VT_FLOAT64, P(wakeup_time_s), SET_PARAMETER},
    {VR_CORRUPT_TIME, VT_FLOAT64, P(corrupt_time_s), SET_PARAMETER},
    {VR_CORRUPT_KIND, VT_INT32, P(corrupt_kind), SET_PARAMETER},
    {VR_LOG_PATH, VT_STRING, P(log_path), SET_PARAMETER},
    {VR_FAIL_TIME, VT_FLOAT64, P(fail_time_s), SET_PARAMETER},
    {VR_FAIL_STATUS, VT_INT32, P(fail_status), SET_PARAMETER},
    {VR_TX_COUNT, VT_INT32, P(tx_count), SET_NEVER},
    {VR_RX_COUNT, VT_INT32, P(rx_count), SET_NEVER},
    {VR_LAST_RX_TIME, VT_FLOAT64, P(last_rx_time_s), SET_NEVER},
    {VR_LAST_RX_ID, VT_INT32, P(last_rx_id), SET_NEVER},
    {VR_CONFIRMS, VT_INT32, P(confirms), SET_NEVER},
    {VR_ARBITRATION_LOST, VT_INT32, P(arbitration_lost), SET_NEVER},
    {VR_FORMAT_ERRORS, VT_INT32, P(format_errors), SET_NEVER},
    {VR_BUS_ERRORS, VT_INT32, P(bus_errors), SET_NEVER},
    {VR_WAKEUPS, VT_INT32, P(wakeups), SET_NEVER},
    {VR_CORRUPT_RX, VT_INT32, P(corrupt_rx), SET_NEVER},
    {VR_LAST_CONFIRM_TIME, VT_FLOAT64, P(last_confirm_time_s), SET_NEVER},
};

const ScalarVar *model_scalar(fmi3ValueReference vr, VarType type)
{
    return scalar_in(SCALARS, sizeof SCALARS / sizeof SCALARS[0], vr, type);
}

void *model_new(Core *c)
{
    (void)c;
    Node *m = calloc(1, sizeof *m);
    if (!m)
        return NULL;
    m->baud_rate_bps = 100000;
    m->frame_id = 0x123;
    m->frame_length = 8;
    m->frame_period_s = 0.01;
    m->bus_off_time_s = m->wakeup_time_s = m->corrupt_time_s = -1.0;
    m->corrupt_kind = 1;
    m->fail_time_s = -1.0;
    m->fail_status = 3;
    m->last_rx_id = -1;
    m->last_rx_time_s = m->last_confirm_time_s = -1.0;
    m->log_path = strdup("");
    return m;
}

void model_free(Core *c)
{
    Node *m = c->model;
    if (!m)
        return;
    if (m->log)
        fclose(m->log);
    buf_free(&m->tx);
    buf_free(&m->tx_given);
    buf_free(&m->rx);
    free(m->log_path);
    free(m);
    c->model = NULL;
}

static void hex(char *out, size_t cap, const uint8_t *data, size_t n)
{
    static const char digits[] = "0123456789abcdef";
    size_t k = 0;
    for (size_t i = 0; i < n && k + 2 < cap; i++) {
        out[k++] = digits[data[i] >> 4];
        out[k++] = digits[data[i] & 15];
    }
    out[k] = 0;
}

static void note(Node *m, const char *direction, double t_s, const char *fmt, ...)
    __attribute__((format(printf, 4, 5)));

static void note(Node *m, const char *direction, double t_s, const char *fmt, ...)
{
    if (!m->log)
        return;
    va_list ap;
    fprintf(m->log, "%s %.17g ", direction, t_s);
    va_start(ap, fmt);
    vfprintf(m->log, fmt, ap);
    va_end(ap);
    fputc('\n', m->log);
    fflush(m->log);
}

static int due(double t_s, double at_s) { return at_s >= 0.0 && t_s >= at_s - TIME_EPS_S; }

/* at a full return (or the end of initialisation) at t_s: what is due goes into tx */
static void sample(Core *c, Node *m, double t_s)
{
    if (!m->configured && due(t_s, m->config_time_s)) {
        m->configured = 1;
        if (m->baud_rate_bps > 0) {
            op_config_baudrate(&m->tx, CFG_CAN_BAUDRATE, (uint32_t)m->baud_rate_bps);
            note(m, "tx", t_s, "configuration kind=%d value=%d", CFG_CAN_BAUDRATE, m->baud_rate_bps);
        }
        if (m->arbitration_lost_behavior) {
            op_config_arbitration_lost(&m->tx, (uint8_t)m->arbitration_lost_behavior);
            note(m, "tx", t_s, "configuration kind=%d value=%d", CFG_ARBITRATION_LOST_BEHAVIOR,
                 m->arbitration_lost_behavior);
        }
    }
    if (!m->bus_off && due(t_s, m->bus_off_time_s)) {
        m->bus_off = 1;
        op_status(&m->tx, STATUS_BUS_OFF);
        note(m, "tx", t_s, "status value=%d", STATUS_BUS_OFF);
    }
    if (!m->wakeup_sent && due(t_s, m->wakeup_time_s)) {
        m->wakeup_sent = 1;
        op_wakeup(&m->tx);
        note(m, "tx", t_s, "wakeup");
    }
    if (!m->corrupt_sent && due(t_s, m->corrupt_time_s)) {
        m->corrupt_sent = 1;
        if (m->corrupt_kind == 2) {
            uint8_t *p = op_begin(&m->tx, OP_CAN_TRANSMIT, 16u + 4u);
            if (p) {
                put_u32(p, (uint32_t)m->frame_id);
                put_u16(p + 6, 6);   /* says 6 data bytes, carries 4 */
                memset(p + 8, 0xEE, 4);
            }
        } else {
            uint8_t *p = op_begin(&m->tx, 0x99u, 12u);
            if (p)
                put_u32(p, 0xDEADBEEFu);
        }
        note(m, "tx", t_s, "corrupt kind=%d", m->corrupt_kind);
    }
    int room = m->max_frames <= 0 || m->tx_count < m->max_frames;
    if (!m->bus_off && room && m->next_frame_s >= 0.0 && due(t_s, m->next_frame_s)) {
        uint8_t data[8];
        int n = m->frame_length;
        char text[17];
        for (int i = 0; i < n; i++)
            data[i] = (uint8_t)(i == 0 ? m->tx_count : 0x11 * i);
        op_can_transmit(&m->tx, (uint32_t)m->frame_id, m->frame_extended, 0, data, (uint16_t)n);
        hex(text, sizeof text, data, (size_t)n);
        note(m, "tx", t_s, "transmit id=%d ide=%d rtr=0 data=%s", m->frame_id, m->frame_extended, text);
        m->tx_count++;
        if (m->frame_period_s > 0.0)
            while (m->next_frame_s <= t_s + TIME_EPS_S)
                m->next_frame_s += m->frame_period_s;
        else
            m->next_frame_s = -1.0;
    }
    if (m->tx.len)
        m->tx_clock = 1;
    (void)c;
}

fmi3Status model_exit_init(Core *c)
{
    Node *m = c->model;
    if (m->frame_length < 0 || m->frame_length > 8)
        return core_error(c, "frame_length is %d: a classic CAN frame carries 0..8 bytes", m->frame_length);
    if (m->arbitration_lost_behavior < 0 || m->arbitration_lost_behavior > 2)
        return core_error(c, "arbitration_lost_behavior is %d: 0 (none), 1 (BUFFER_AND_RETRANSMIT) or 2 "
                          "(DISCARD_AND_NOTIFY)", m->arbitration_lost_behavior);
    if (m->log_path && m->log_path[0]) {
        m->log = fopen(m->log_path, "w");
        if (!m->log)
            return core_error(c, "cannot write log_path %s", m->log_path);
    }
    m->next_frame_s = m->first_frame_s;
    sample(c, m, c->time_s);
    return fmi3OK;
}

fmi3Status model_do_step(Core *c, double t_s, double h_s, fmi3Boolean *event_needed)
{
    Node *m = c->model;
    if (m->fail_time_s >= 0.0 && t_s + h_s > m->fail_time_s) {
        /* a foreign FMU that gives up: its importer must end the run and say who and where */
        core_log(c, (fmi3Status)m->fail_status, "logStatusError", "t=%.17g: the node gives up (fail_time_s)",
                 t_s + h_s);
        return (fmi3Status)m->fail_status;
    }
    c->time_s = t_s + h_s;
    sample(c, m, c->time_s);
    *event_needed = m->tx_clock ? fmi3True : fmi3False;
    return fmi3OK;
}

static void take_rx(Core *c, Node *m)
{
    double t_s = c->time_s;
    size_t pos = 0;
    Op op;
    const char *why;
    int r;
    char text[2 * 64 + 1];
    while ((r = lsbus_next(m->rx.data, m->rx.len, &pos, &op, &why)) != 0) {
        const uint8_t *a = op.bytes + OP_HEADER_BYTES;
        if (r < 0) {
            m->corrupt_rx++;
            note(m, "rx", t_s, "corrupt why=%s", why);
            core_log(c, fmi3Warning, "logStatusWarning", "t=%.17g: corrupt operation received (%s)", t_s, why);
            continue;
        }
        switch (op.op_code) {
        case OP_CAN_TRANSMIT:
        case OP_CAN_FD_TRANSMIT: {
            int fd = op.op_code == OP_CAN_FD_TRANSMIT;
            uint16_t dl = get_u16(a + (fd ? 7 : 6));
            hex(text, sizeof text, a + (fd ? 9 : 8), dl);
            m->rx_count++;
            m->last_rx_id = (int)get_u32(a);
            m->last_rx_time_s = t_s;
            note(m, "rx", t_s, "%s id=%u ide=%u rtr=%u data=%s", fd ? "fd_transmit" : "transmit", get_u32(a),
                 a[4], fd ? 0u : a[5], text);
            break;
        }
        case OP_CONFIRM:
            m->confirms++;
            m->last_confirm_time_s = t_s;
            note(m, "rx", t_s, "confirm id=%u", get_u32(a));
            break;
        case OP_ARBITRATION_LOST:
            m->arbitration_lost++;   /* the frame is not sent again: the test counts what got through */
            note(m, "rx", t_s, "arbitration_lost id=%u", get_u32(a));
            break;
        case OP_BUS_ERROR:
            m->bus_errors++;
            note(m, "rx", t_s, "bus_error id=%u code=%u flag=%u sender=%u", get_u32(a), a[4], a[5], a[6]);
            break;
        case OP_FORMAT_ERROR:
            m->format_errors++;
            hex(text, sizeof text, a + 2, get_u16(a) > 64 ? 64 : get_u16(a));
            note(m, "rx", t_s, "format_error data=%s", text);
            break;
        case OP_WAKEUP:
            m->wakeups++;
            note(m, "rx", t_s, "wakeup");
            break;
        case OP_CONFIGURATION:   /* a network FMU ignores these (CAN section) */
            note(m, "rx", t_s, "configuration");
            break;
        case OP_STATUS:
            note(m, "rx", t_s, "status");
            break;
        default:
            note(m, "rx", t_s, "other op=%u", op.op_code);
        }
    }
    m->rx.len = 0;
    m->rx_pending = 0;
}

fmi3Status model_update_discrete(Core *c)
{
    Node *m = c->model;
    if (m->rx_pending)
        take_rx(c, m);
    return fmi3OK;
}

fmi3Status model_enter_step(Core *c)
{
    Node *m = c->model;
    if (m->rx_pending)
        take_rx(c, m);
    m->tx_given.len = 0;
    m->rx_clock = 0;
    m->tx_clock = 0;
    return fmi3OK;
}

fmi3Status model_get_binary(Core *c, fmi3ValueReference vr, const fmi3Byte **value, size_t *size)
{
    Node *m = c->model;
    if (vr == VR_RX_DATA) {
        *value = m->rx.data;
        *size = m->rx.len;
        return fmi3OK;
    }
    if (vr != VR_TX_DATA)
        return core_error(c, "fmi3GetBinary: no Binary with value reference %u", (unsigned)vr);
    if (c->mode == MODE_EVENT && m->tx.len) {
        uint8_t *p = buf_grow(&m->tx_given, m->tx.len);
        if (!p)
            return fmi3Fatal;
        memcpy(p, m->tx.data, m->tx.len);
        m->tx.len = 0;
    }
    *value = m->tx_given.data;
    *size = m->tx_given.len;
    return fmi3OK;
}

fmi3Status model_set_binary(Core *c, fmi3ValueReference vr, const fmi3Byte *value, size_t size)
{
    Node *m = c->model;
    if (vr != VR_RX_DATA)
        return core_error(c, "fmi3SetBinary: value reference %u is not CAN.Rx_Data", (unsigned)vr);
    if (c->mode != MODE_EVENT || !m->rx_clock)
        return core_error(c, "CAN.Rx_Data can only be set in Event Mode with CAN.Rx_Clock active (%s, clock %s)",
                          core_mode_name(c->mode), m->rx_clock ? "active" : "inactive");
    if (m->rx_pending) {   /* a second buffer in the same event: both are taken */
        uint8_t *p = buf_grow(&m->rx, size);
        if (p && size)
            memcpy(p, value, size);
    } else {
        buf_set(&m->rx, value, size);
    }
    m->rx_pending = 1;
    return fmi3OK;
}

fmi3Status model_get_clock(Core *c, fmi3ValueReference vr, fmi3Clock *value)
{
    Node *m = c->model;
    if (vr != VR_TX_CLOCK)
        return core_error(c, "fmi3GetClock: value reference %u is not the output clock CAN.Tx_Clock", (unsigned)vr);
    *value = m->tx_clock ? fmi3ClockActive : fmi3ClockInactive;
    m->tx_clock = 0;   /* an output clock reads active once per tick */
    return fmi3OK;
}

fmi3Status model_set_clock(Core *c, fmi3ValueReference vr, fmi3Clock value)
{
    Node *m = c->model;
    if (vr != VR_RX_CLOCK)
        return core_error(c, "fmi3SetClock: value reference %u is not the input clock CAN.Rx_Clock", (unsigned)vr);
    m->rx_clock = value ? 1 : 0;
    return fmi3OK;
}

fmi3Status model_get_interval(Core *c, fmi3ValueReference vr, double *interval_s, fmi3IntervalQualifier *q)
{
    (void)interval_s; (void)q;
    return core_error(c, "fmi3GetIntervalDecimal: value reference %u: this FMU has no time-based clock",
                      (unsigned)vr);
}

void model_terminate(Core *c)
{
    Node *m = c->model;
    if (m->log) {
        fclose(m->log);
        m->log = NULL;
    }
}
