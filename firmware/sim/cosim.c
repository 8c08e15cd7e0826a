/*
 * Firmware in the loop: see cosim.h. Built as a shared library for Python (ctypes)
 * against Debian's simavr 1.6, whose quirks are worked around here:
 *   - its TWI master reports status codes one step late: the TWI is modelled here
 *     (ATmega1284P datasheet, master transmitter/receiver, polled TWINT), and so is
 *     the bus both boards share;
 *   - its UART counts a parity bit that 8N1 does not have (11 bit times a byte):
 *     the byte time is set again after each UBRR write, 10 bit times;
 *   - its idle sleep callback usleep()s to pace simulated time to the wall clock:
 *     replaced (time is the caller's);
 *   - its ADC scales by 1023, the chip by 1024: the caller compensates (the
 *     millivolts it passes are chosen for the code the chip would read).
 */
#define _GNU_SOURCE
#include "cosim.h"

#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "avr_adc.h"
#include "avr_ioport.h"
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_elf.h"
#include "sim_io.h"
#include "sim_irq.h"

#define NS_PER_CYCLE (1000000000u / COSIM_HZ)
#define NEVER UINT64_MAX

/* ATmega1284P data addresses */
#define PINB_ADDR 0x23u
#define PINC_ADDR 0x26u
#define DDRC_ADDR 0x27u
#define PORTC_ADDR 0x28u
#define MCUSR_ADDR 0x54u
#define SPL_ADDR 0x5Du
#define TCCR1A_ADDR 0x80u
#define TCCR1B_ADDR 0x81u
#define ICR1_ADDR 0x86u
#define OCR1A_ADDR 0x88u
#define OCR1B_ADDR 0x8Au
#define TCCR3A_ADDR 0x90u
#define TCCR3B_ADDR 0x91u
#define ICR3_ADDR 0x96u
#define OCR3A_ADDR 0x98u
#define OCR3B_ADDR 0x9Au
#define TWBR_ADDR 0xB8u
#define TWSR_ADDR 0xB9u
#define TWAR_ADDR 0xBAu
#define TWDR_ADDR 0xBBu
#define TWCR_ADDR 0xBCu
#define UCSR0A_ADDR 0xC0u
#define UCSR0B_ADDR 0xC1u
#define UCSR0C_ADDR 0xC2u
#define UBRR0L_ADDR 0xC4u
#define UBRR0H_ADDR 0xC5u
#define RXEN0_BIT 0x10u
#define U2X0_BIT 0x02u
#define EXTRF 0x02u

#define TWINT 0x80u
#define TWEA 0x40u
#define TWSTA 0x20u
#define TWSTO 0x10u
#define TWEN 0x04u
#define SCL_BIT 0x01u /* PC0 */
#define SDA_BIT 0x02u /* PC1 */

#define OP_WDR 0x95A8u
#define BLCTRL_BASE 0x29u
#define MAX_PROFILES 8
/* The boards take turns running this many cycles ahead of each other: 0.5 us, a
 * tenth of an I2C bit at 200 kHz (the only place their timing meets). */
#define SKEW_CYCLES 10u
/* A START requested later than this after another master's START condition finds the
 * bus busy and waits; earlier, both masters start (I2C fast mode t_HD;STA = 0.6 us). */
#define START_HOLD_CYCLES 12u
/* hal_servo_set writes OCRnx (two bytes) then TCCRnA per channel, the four channels one
 * after the other within a few us: writes closer than this are one servo update */
#define SERVO_SETTLE_CYCLES 400u

/* ---------------------------------------------------------------- types -- */

enum { TW_IDLE, TW_WAIT_BUS, TW_STARTED, TW_SLA_WAIT, TW_MT, TW_MR };

typedef struct {
    int phase;
    uint64_t fire_at;   /* TWINT rises at this time (NEVER: not scheduled) */
    uint8_t status;     /* TWSR at that time */
    uint64_t req_at;    /* START requested (TW_WAIT_BUS) */
    int slave;          /* addressed BL-Ctrl, -1 none */
    uint8_t sla;        /* SLA+R/W written (TW_SLA_WAIT: the contest is not decided yet) */
    uint64_t sla_at;
    int pending_write;  /* the data byte in flight is a setpoint: record it at fire time */
    uint8_t write_code;
} twm_t;

typedef struct {
    const char *name;
    uint32_t addr;
    uint64_t calls, cycles, max;
    int active;
    uint16_t sp_entry;
    uint64_t t_entry;
} profile_t;

typedef struct {
    uint64_t start; /* the byte's start bit, global cycles */
    uint8_t byte;
} rx_byte_t;

typedef struct {
    void *data;
    size_t len, cap, head, size;
} queue_t;

struct cosim;

typedef struct {
    struct cosim *c;
    int index;
    avr_t *avr;
    int powered, crashed;
    uint64_t power_on;   /* global cycle of the power-on reset */
    uint64_t base;       /* global cycle of the last reset (avr->cycle restarts at 0) */
    avr_uart_t *uart;
    avr_irq_t *uart_in;
    avr_io_write_t ubrr_write;
    void *ubrr_param;
    uint64_t byte_cycles; /* the firmware's UART, from UBRR */
    queue_t rx;          /* rx_byte_t from the host, by start time */
    uint64_t line_free;  /* host -> board line busy until */
    queue_t tx;          /* cosim_byte_t to the host */
    twm_t tw;
    uint8_t gpio_key;
    /* watchdog kicks = main-loop iterations */
    uint64_t last_wdr, loop_max, loop_sum, loop_n;
    profile_t prof[MAX_PROFILES];
    int nprof;
    uint8_t wake_tag[3]; /* params of the wake-up timers: host byte, TWI step, target */
    int hung;
    uint32_t hang_pc;
    uint8_t hang_saved[2];
    uint16_t sp_min;     /* deepest stack seen (0: not yet) */
    /* counters */
    uint64_t resets, wdt_resets, rx_lost, twi_starts, twi_arb_lost, twi_abandoned;
    elf_firmware_t fw;
} board_t;

typedef struct {
    uint8_t setpoint, speed;
    int nack;
    uint64_t stretch;
    int hold_clocks;     /* -1: no fault; 0: for ever; k: released after k SCL clocks */
    uint64_t writes, reads;
} blctrl_t;

struct cosim {
    board_t b[COSIM_BOARDS];
    uint64_t now;        /* global cycles reached by the last advance */
    uint64_t host_byte_cycles;
    uint32_t adc_mv[8];
    int uc_kill;         /* the uC board's PB0 pulled low */
    uint32_t uc_vbat_pin_mv; /* the uC board's ADC7, after the divider */
    blctrl_t bl[COSIM_BLCTRLS];
    queue_t setpoints;   /* cosim_setpoint_t */
    queue_t resets;      /* cosim_reset_t */
    queue_t servos;      /* cosim_servo_t */
    /* the uC board's servo registers: OCR1A/B, OCR3A/B (bytes) and TCCR1A/B, TCCR3A/B */
    uint64_t servo_ocr_key, servo_tccr_key;
    uint64_t servo_changed_at; /* last write seen (global cycles); NEVER: none pending */
    uint32_t servo_pulse[4];   /* as last reported */
    /* the I2C bus */
    int owner;           /* master between its START and STOP, -1 none */
    int contender;       /* a master whose START overlapped the owner's (arbitration) */
    uint64_t start_at;   /* the owner's START condition */
    uint64_t free_at;    /* end of the last STOP */
    int busy_no_owner;   /* a START (or SDA held low) with no STOP since: bus busy */
    int stuck;           /* a BL-Ctrl holds SDA low */
    int stuck_pending;   /* a hold_sda fault waits for the bus to be idle */
    int stuck_slave;
    int stuck_clocks_left;
    uint8_t scl, sda;    /* wired-AND line levels */
    uint64_t contests, gpio_stops, gpio_clocks;
};

/* ---------------------------------------------------------------- queue -- */

static void q_init(queue_t *q, size_t size)
{
    memset(q, 0, sizeof *q);
    q->size = size;
}

static void *q_push(queue_t *q)
{
    if (q->head > 0 && q->head == q->len) {
        q->head = q->len = 0;
    }
    if (q->len == q->cap) {
        if (q->head > 0) { /* compact */
            memmove(q->data, (char *)q->data + q->head * q->size, (q->len - q->head) * q->size);
            q->len -= q->head;
            q->head = 0;
        } else {
            size_t cap = q->cap ? 2 * q->cap : 256;
            void *p = realloc(q->data, cap * q->size);
            if (p == NULL) {
                abort(); /* out of memory in a test harness: nothing sensible to do */
            }
            q->data = p;
            q->cap = cap;
        }
    }
    return (char *)q->data + q->len++ * q->size;
}

static void *q_front(queue_t *q)
{
    return q->head < q->len ? (char *)q->data + q->head * q->size : NULL;
}

static size_t q_take(queue_t *q, void *out, size_t cap)
{
    size_t n = q->len - q->head;
    if (n > cap) {
        n = cap;
    }
    memcpy(out, (char *)q->data + q->head * q->size, n * q->size);
    q->head += n;
    return n;
}

/* ---------------------------------------------------------------- time --- */

static uint64_t now_of(const board_t *b)
{
    /* the global time of a board: its core's cycles since its last reset, plus then */
    return b->powered ? b->base + b->avr->cycle : b->power_on;
}

static uint64_t ns_of(uint64_t cycles)
{
    return cycles * NS_PER_CYCLE;
}

/* --------------------------------------------------------------- wake ---- */

/*
 * The firmware sleeps between interrupts (hal_idle), and simavr then skips a core
 * ahead to its next cycle timer. The events this file makes (a host byte's start
 * bit, a TWI step's end) and the caller's time are not simavr's: a no-op timer at
 * each one keeps a sleeping core from skipping past it.
 */
static avr_cycle_count_t wake_noop(avr_t *avr, avr_cycle_count_t when, void *param)
{
    (void)avr;
    (void)when;
    (void)param;
    return 0;
}


static void wake_at(board_t *b, uint64_t t, int kind)
{
    if (!b->powered || t == UINT64_MAX) {
        return;
    }
    uint64_t now = now_of(b);
    avr_cycle_timer_register(b->avr, t > now ? t - now : 0u, wake_noop, &b->wake_tag[kind]);
}

/* ---------------------------------------------------------------- log ---- */

static void quiet_logger(avr_t *avr, const int level, const char *fmt, va_list ap)
{
    (void)avr;
    if (level == LOG_ERROR) { /* not simavr's chatter ("Loaded .text", UART set-up) */
        vfprintf(stderr, fmt, ap);
    }
}

/* ---------------------------------------------------------------- UART --- */

static void uart_out_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    board_t *b = (board_t *)param;
    cosim_byte_t *e = q_push(&b->tx);
    /* simavr raises this when the byte enters the shifter; the host has it a byte later */
    e->t_ns = ns_of(now_of(b) + b->byte_cycles);
    e->byte = (uint8_t)value;
}

/* After simavr's own handler: 8N1 is 10 bit times, simavr counts 11 (a parity bit). */
static void ubrr_write_hook(struct avr_t *avr, avr_io_addr_t addr, uint8_t v, void *param)
{
    board_t *b = (board_t *)param;
    b->ubrr_write(avr, addr, v, b->ubrr_param);
    uint32_t ubrr = (uint32_t)avr->data[UBRR0L_ADDR] |
                    ((uint32_t)(avr->data[UBRR0H_ADDR] & 0x0Fu) << 8);
    uint64_t bit = (uint64_t)(ubrr + 1u) * ((avr->data[UCSR0A_ADDR] & U2X0_BIT) ? 8u : 16u);
    uint8_t ucsrc = avr->data[UCSR0C_ADDR];
    unsigned data_bits = 5u + ((ucsrc >> 1) & 3u);
    unsigned parity = (ucsrc & 0x30u) ? 1u : 0u;
    unsigned stop = (ucsrc & 0x08u) ? 2u : 1u;
    b->byte_cycles = bit * (1u + data_bits + parity + stop);
    b->uart->cycles_per_byte = b->byte_cycles;
}

static avr_uart_t *find_uart0(avr_t *avr)
{
    for (avr_io_t *io = avr->io_port; io != NULL; io = io->next) {
        if (io->kind != NULL && strcmp(io->kind, "uart") == 0 && ((avr_uart_t *)io)->name == '0') {
            return (avr_uart_t *)io;
        }
    }
    return NULL;
}

/* Host bytes whose start bit has come enter the UART (simavr raises RXC a byte time
 * later: when the stop bit is in). A receiver that is off (boot, reset) loses them. */
static void uart_feed(board_t *b, uint64_t t)
{
    rx_byte_t *r;
    while ((r = q_front(&b->rx)) != NULL && r->start <= t) {
        if (b->avr->data[UCSR0B_ADDR] & RXEN0_BIT) {
            avr_raise_irq(b->uart_in, r->byte);
        } else {
            b->rx_lost++;
        }
        b->rx.head++;
        if ((r = q_front(&b->rx)) != NULL) {
            wake_at(b, r->start, 0);
        }
    }
}

/* ----------------------------------------------------------------- bus --- */

static uint64_t bit_cycles(const board_t *b)
{
    unsigned ps = b->avr->data[TWSR_ADDR] & 0x03u;
    return 16u + 2u * (uint64_t)b->avr->data[TWBR_ADDR] * (1u << (2u * ps));
}

static int slave_at(uint8_t sla)
{
    unsigned addr7 = sla >> 1;
    if (addr7 < BLCTRL_BASE || addr7 >= BLCTRL_BASE + COSIM_BLCTRLS) {
        return -1;
    }
    return (int)(addr7 - BLCTRL_BASE);
}

static void tw_schedule(board_t *b, uint64_t at, uint8_t status)
{
    b->tw.fire_at = at;
    b->tw.status = status;
    wake_at(b, at, 1);
}

/* The bus is free: give it to the master that has waited longest. */
static void bus_grant(struct cosim *c)
{
    if (c->owner >= 0 || c->busy_no_owner || c->stuck) {
        return;
    }
    board_t *w = NULL;
    for (int k = 0; k < COSIM_BOARDS; ++k) {
        board_t *b = &c->b[k];
        if (b->tw.phase == TW_WAIT_BUS && (w == NULL || b->tw.req_at < w->tw.req_at)) {
            w = b;
        }
    }
    if (w == NULL) {
        return;
    }
    uint64_t bit = bit_cycles(w);
    uint64_t s = w->tw.req_at > c->free_at + bit ? w->tw.req_at : c->free_at + bit; /* t_BUF */
    c->owner = w->index;
    c->start_at = s;
    w->tw.phase = TW_STARTED;
    tw_schedule(w, s + bit, 0x08u);
}

/* A hold_sda fault starts when the bus is idle (a glitch between transfers). */
static void bus_maybe_stick(struct cosim *c)
{
    if (!c->stuck_pending || c->owner >= 0 || c->contender >= 0) {
        return;
    }
    c->stuck_pending = 0;
    c->stuck = 1;
    c->busy_no_owner = 1; /* SDA fell: the TWI units see a START and wait for a STOP */
    c->stuck_clocks_left = c->bl[c->stuck_slave].hold_clocks;
}

static void bus_lines(struct cosim *c);

static void bus_release(struct cosim *c, uint64_t t)
{
    c->owner = -1;
    c->free_at = t;
    bus_maybe_stick(c);
    bus_lines(c);
    bus_grant(c);
}

/* Arbitration: both masters sent SLA after overlapping STARTs; the first bit where
 * they differ (MSB first) is won by the one sending 0 (wired AND). */
static void bus_contest(struct cosim *c, board_t *x, board_t *y)
{
    uint64_t t = x->tw.sla_at > y->tw.sla_at ? x->tw.sla_at : y->tw.sla_at;
    uint64_t bit = bit_cycles(x);
    int k = 0;
    while (k < 8 && (((x->tw.sla ^ y->tw.sla) >> (7 - k)) & 1u) == 0) {
        ++k;
    }
    board_t *loser;
    if (k == 8) {
        loser = c->contender == x->index ? x : y; /* same SLA: not on this vehicle */
    } else {
        loser = ((x->tw.sla >> (7 - k)) & 1u) ? x : y;
    }
    board_t *winner = loser == x ? y : x;
    c->contests++;
    loser->tw.phase = TW_IDLE;
    loser->twi_arb_lost++;
    tw_schedule(loser, t + (uint64_t)(k + 1) * bit, 0x38u);
    c->owner = winner->index;
    c->contender = -1;
    winner->tw.sla_at = t;
    winner->tw.phase = TW_STARTED; /* addressed below as a lone master */
}

static void tw_address(struct cosim *c, board_t *b, uint64_t t)
{
    uint8_t sla = b->tw.sla;
    int s = slave_at(sla);
    int ack = s >= 0 && !c->bl[s].nack;
    uint64_t stretch = s >= 0 ? c->bl[s].stretch : 0u;
    b->tw.slave = ack ? s : -1;
    if (sla & 1u) {
        b->tw.phase = TW_MR;
        tw_schedule(b, t + 9u * bit_cycles(b) + stretch, ack ? 0x40u : 0x48u);
    } else {
        b->tw.phase = TW_MT;
        tw_schedule(b, t + 9u * bit_cycles(b) + stretch, ack ? 0x18u : 0x20u);
    }
}

static void tw_disable(struct cosim *c, board_t *b)
{
    if (c->owner == b->index) {
        c->owner = -1;
        c->busy_no_owner = 1; /* released without a STOP: busy for the other master */
        if (c->contender >= 0) { /* the other one goes on alone */
            board_t *o = &c->b[c->contender];
            c->owner = o->index;
            c->contender = -1;
            c->busy_no_owner = 0;
            if (o->tw.phase == TW_SLA_WAIT) {
                tw_address(c, o, o->tw.sla_at > now_of(b) ? o->tw.sla_at : now_of(b));
            }
        }
    } else if (c->contender == b->index) {
        c->contender = -1;
        board_t *o = &c->b[c->owner];
        if (o->tw.phase == TW_SLA_WAIT) {
            tw_address(c, o, o->tw.sla_at > now_of(b) ? o->tw.sla_at : now_of(b));
        }
    }
    if (b->tw.phase == TW_WAIT_BUS) {
        b->twi_abandoned++;
    }
    b->tw.phase = TW_IDLE;
    b->tw.fire_at = NEVER;
    b->tw.slave = -1;
    b->tw.pending_write = 0;
}

static void twcr_write(struct avr_t *avr, avr_io_addr_t addr, uint8_t v, void *param)
{
    (void)addr;
    board_t *b = (board_t *)param;
    struct cosim *c = b->c;
    uint64_t t = now_of(b);
    uint8_t old = avr->data[TWCR_ADDR];
    /* TWINT is cleared by writing one to it; writing zero leaves it. */
    uint8_t keep = (v & TWINT) ? 0u : (uint8_t)(old & TWINT);
    avr->data[TWCR_ADDR] = (uint8_t)((v & (uint8_t)~TWINT) | keep);
    if (!(v & TWEN)) {
        tw_disable(c, b);
        avr->data[TWSR_ADDR] = (uint8_t)((avr->data[TWSR_ADDR] & 0x03u) | 0xF8u);
        bus_lines(c);
        return;
    }
    if (!(v & TWINT)) {
        return; /* no new operation */
    }
    if (v & TWSTO) {
        avr->data[TWCR_ADDR] &= (uint8_t)~TWSTO; /* on the bus at once */
        avr->data[TWSR_ADDR] = (uint8_t)((avr->data[TWSR_ADDR] & 0x03u) | 0xF8u);
        b->tw.phase = TW_IDLE;
        b->tw.fire_at = NEVER;
        if (c->owner == b->index) {
            bus_release(c, t + bit_cycles(b) / 2u);
        }
        return;
    }
    if (v & TWSTA) {
        b->twi_starts++;
        b->tw.slave = -1;
        if (c->owner == b->index) { /* repeated START */
            b->tw.phase = TW_STARTED;
            tw_schedule(b, t + bit_cycles(b), 0x10u);
            return;
        }
        b->tw.phase = TW_WAIT_BUS;
        b->tw.req_at = t;
        b->tw.fire_at = NEVER;
        if (c->owner >= 0 && c->contender < 0 && t <= c->start_at + START_HOLD_CYCLES &&
            c->b[c->owner].tw.phase == TW_STARTED) {
            /* our START comes before the owner's is on the bus (or within its hold
             * time): both TWI units go on, the address decides */
            c->contender = b->index;
            b->tw.phase = TW_STARTED;
            uint64_t done = c->start_at + bit_cycles(b); /* the owner's START completes */
            tw_schedule(b, done > t ? done : t, 0x08u);
            return;
        }
        bus_grant(c);
        return;
    }
    switch (b->tw.phase) {
    case TW_STARTED: {
        b->tw.sla = avr->data[TWDR_ADDR];
        b->tw.sla_at = t;
        int other = c->owner == b->index     ? c->contender
                    : c->contender == b->index ? c->owner
                                               : -1;
        if (other >= 0) {
            board_t *o = &c->b[other];
            if (o->tw.phase == TW_SLA_WAIT) {
                bus_contest(c, b, o);
                board_t *w = &c->b[c->owner];
                tw_address(c, w, w->tw.sla_at);
            } else {
                b->tw.phase = TW_SLA_WAIT; /* SCL held low by the slower master */
                b->tw.fire_at = NEVER;
            }
            return;
        }
        tw_address(c, b, t);
        break;
    }
    case TW_MT:
        if (b->tw.slave >= 0) {
            b->tw.pending_write = 1;
            b->tw.write_code = avr->data[TWDR_ADDR];
            tw_schedule(b, t + 9u * bit_cycles(b) + c->bl[b->tw.slave].stretch, 0x28u);
        } else {
            tw_schedule(b, t + 9u * bit_cycles(b), 0x30u);
        }
        break;
    case TW_MR:
        tw_schedule(b,
                    t + 9u * bit_cycles(b) +
                        (b->tw.slave >= 0 ? c->bl[b->tw.slave].stretch : 0u),
                    (v & TWEA) ? 0x50u : 0x58u);
        break;
    default:
        break; /* TWINT cleared after a lost arbitration: not addressed, nothing to do */
    }
}

static void tw_fire(struct cosim *c, board_t *b)
{
    avr_t *avr = b->avr;
    twm_t *w = &b->tw;
    w->fire_at = NEVER;
    int s = w->slave;
    if (w->phase == TW_MR && (w->status == 0x50u || w->status == 0x58u)) {
        avr->data[TWDR_ADDR] = s >= 0 ? c->bl[s].speed : 0xFFu; /* nobody drives SDA: 1s */
        if (s >= 0) {
            c->bl[s].reads++;
        }
    }
    if (w->pending_write && s >= 0) {
        w->pending_write = 0;
        c->bl[s].setpoint = w->write_code;
        c->bl[s].writes++;
        cosim_setpoint_t *e = q_push(&c->setpoints);
        e->t_ns = ns_of(now_of(b));
        e->board = (uint8_t)b->index;
        e->motor = (uint8_t)s;
        e->code = w->write_code;
    }
    avr->data[TWSR_ADDR] = (uint8_t)((avr->data[TWSR_ADDR] & 0x03u) | w->status);
    avr->data[TWCR_ADDR] |= TWINT;
}

static void twi_install(board_t *b)
{
    avr_t *avr = b->avr;
    avr->io[AVR_DATA_TO_IO(TWCR_ADDR)].w.c = twcr_write;
    avr->io[AVR_DATA_TO_IO(TWCR_ADDR)].w.param = b;
    avr->io[AVR_DATA_TO_IO(TWCR_ADDR)].r.c = NULL;
    static const uint8_t plain[] = {TWDR_ADDR, TWSR_ADDR, TWAR_ADDR};
    for (size_t i = 0; i < sizeof plain; ++i) {
        avr->io[AVR_DATA_TO_IO(plain[i])].w.c = NULL;
        avr->io[AVR_DATA_TO_IO(plain[i])].r.c = NULL;
    }
    b->tw.phase = TW_IDLE;
    b->tw.fire_at = NEVER;
    b->tw.slave = -1;
}

/* Pin level of PC0/PC1 on the wire: a board whose TWI is off drives a line low when
 * its pin is an output at 0 (the recovery's open drain); a stuck BL-Ctrl holds SDA. */
static uint8_t gpio_key(const board_t *b)
{
    const uint8_t *d = b->avr->data;
    if (!b->powered) {
        return 0x80u;
    }
    return (uint8_t)(((d[TWCR_ADDR] & TWEN) ? 0x40u : 0u) | ((d[DDRC_ADDR] & 3u) << 2) |
                     (d[PORTC_ADDR] & 3u));
}

static void bus_lines(struct cosim *c)
{
    uint8_t scl = 1, sda = 1;
    for (int k = 0; k < COSIM_BOARDS; ++k) {
        board_t *b = &c->b[k];
        b->gpio_key = gpio_key(b);
        if (!b->powered || (b->avr->data[TWCR_ADDR] & TWEN)) {
            continue;
        }
        uint8_t ddr = b->avr->data[DDRC_ADDR], port = b->avr->data[PORTC_ADDR];
        if ((ddr & SCL_BIT) && !(port & SCL_BIT)) {
            scl = 0;
        }
        if ((ddr & SDA_BIT) && !(port & SDA_BIT)) {
            sda = 0;
        }
    }
    if (c->stuck) {
        sda = 0;
    }
    uint64_t t = now_of(&c->b[0]) > now_of(&c->b[1]) ? now_of(&c->b[0]) : now_of(&c->b[1]);
    if (scl && !c->scl) {
        c->gpio_clocks++; /* only a board bit-banging can pull SCL low in this model */
        if (c->stuck && c->stuck_clocks_left > 0 && --c->stuck_clocks_left == 0) {
            c->stuck = 0;
            sda = 1;
            for (int k = 0; k < COSIM_BOARDS; ++k) {
                board_t *b = &c->b[k];
                const uint8_t *d = b->avr->data;
                if (b->powered && !(d[TWCR_ADDR] & TWEN) && (d[DDRC_ADDR] & SDA_BIT) &&
                    !(d[PORTC_ADDR] & SDA_BIT)) {
                    sda = 0; /* a board still drives it */
                }
            }
        }
    }
    if (scl && c->scl && sda && !c->sda) { /* SDA rises while SCL is high: STOP */
        if (c->owner < 0) {
            c->busy_no_owner = 0;
            c->gpio_stops++;
            c->scl = scl;
            c->sda = sda;
            bus_release(c, t);
            return;
        }
    }
    if (scl && c->scl && !sda && c->sda && !c->stuck) { /* SDA falls while SCL is high: START */
        c->busy_no_owner = 1;
    }
    c->scl = scl;
    c->sda = sda;
    for (int k = 0; k < COSIM_BOARDS; ++k) {
        board_t *b = &c->b[k];
        if (b->powered) {
            uint8_t *pin = &b->avr->data[PINC_ADDR];
            *pin = (uint8_t)((*pin & (uint8_t)~(SCL_BIT | SDA_BIT)) | (scl ? SCL_BIT : 0u) |
                             (sda ? SDA_BIT : 0u));
        }
    }
}

/* -------------------------------------------------------------- boards --- */

static void sleep_nothing(avr_t *avr, avr_cycle_count_t how_long)
{
    (void)avr;
    (void)how_long; /* simulated time is the caller's: never pace to the wall clock */
}

static void apply_adc(struct cosim *c)
{
    board_t *b = &c->b[COSIM_IMU];
    for (unsigned ch = 0; ch < 8; ++ch) {
        avr_raise_irq(avr_io_getirq(b->avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0 + (int)ch),
                      c->adc_mv[ch]);
    }
}

/* The uC board's PB0 and ADC7 (cosim_set_uc_kill, cosim_set_uc_vbat_mv). The pin's level
 * is the "external" default simavr gives an input (so the firmware's pull-up write does
 * not lift a killed pin), raised now and written into PINB (a reset cleared it). */
static void apply_uc_inputs(struct cosim *c)
{
    avr_t *avr = c->b[COSIM_UC].avr;
    uint8_t level = c->uc_kill ? 0u : 1u;
    avr_ioport_external_t e;
    memset(&e, 0, sizeof e);
    e.name = 'B';
    e.mask = 1u;
    e.value = level;
    avr_ioctl(avr, AVR_IOCTL_IOPORT_SET_EXTERNAL('B'), &e);
    avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 0), level);
    avr->data[PINB_ADDR] = (uint8_t)((avr->data[PINB_ADDR] & 0xFEu) | level);
    avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC7), c->uc_vbat_pin_mv);
}

static int board_open(struct cosim *c, int index, const char *elf, uint64_t power_on, char *err,
                      size_t errlen)
{
    board_t *b = &c->b[index];
    b->c = c;
    b->index = index;
    b->power_on = power_on;
    q_init(&b->rx, sizeof(rx_byte_t));
    q_init(&b->tx, sizeof(cosim_byte_t));
    if (elf_read_firmware(elf, &b->fw) != 0) {
        snprintf(err, errlen, "cannot read %s", elf);
        return -1;
    }
    /* The flashable ELF carries no simavr section: name the chip and clock here. */
    strcpy(b->fw.mmcu, "atmega1284p");
    b->fw.frequency = COSIM_HZ;
    b->avr = avr_make_mcu_by_name(b->fw.mmcu);
    if (b->avr == NULL) {
        snprintf(err, errlen, "simavr does not know %s", b->fw.mmcu);
        return -1;
    }
    avr_t *avr = b->avr;
    avr_init(avr);
    avr_load_firmware(avr, &b->fw);
    avr->log = LOG_ERROR;
    avr->sleep = sleep_nothing;
    avr->vcc = avr->avcc = avr->aref = 5000;

    b->uart = find_uart0(avr);
    if (b->uart == NULL) {
        snprintf(err, errlen, "no UART0 in simavr's %s", b->fw.mmcu);
        return -1;
    }
    uint32_t flags = 0; /* no console echo, no usleep() when the firmware polls UCSR0A */
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    b->uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                            uart_out_hook, b);
    b->ubrr_write = avr->io[AVR_DATA_TO_IO(UBRR0L_ADDR)].w.c;
    b->ubrr_param = avr->io[AVR_DATA_TO_IO(UBRR0L_ADDR)].w.param;
    if (b->ubrr_write == NULL) {
        snprintf(err, errlen, "simavr has no UBRR0L handler");
        return -1;
    }
    avr->io[AVR_DATA_TO_IO(UBRR0L_ADDR)].w.c = ubrr_write_hook;
    avr->io[AVR_DATA_TO_IO(UBRR0L_ADDR)].w.param = b;
    b->byte_cycles = 10u * COSIM_HZ / 9600u; /* until the firmware sets UBRR */
    twi_install(b);
    b->last_wdr = NEVER;
    return 0;
}

/* A reset at global time `at`: simavr may or may not restart avr->cycle at 0 (it
 * does from the watchdog's timer, not from avr_reset() in 1.6): the board's time
 * goes on from `at` either way. */
static void board_reset_bookkeeping(struct cosim *c, board_t *b, uint64_t at, uint8_t mcusr)
{
    b->base = at - b->avr->cycle;
    b->resets++;
    if (mcusr & 0x08u) {
        b->wdt_resets++;
    }
    cosim_reset_t *e = q_push(&c->resets);
    e->t_ns = ns_of(at);
    e->board = (uint8_t)b->index;
    e->mcusr = mcusr;
    tw_disable(c, b);
    b->last_wdr = NEVER;
    for (int k = 0; k < b->nprof; ++k) {
        b->prof[k].active = 0;
    }
    if (b->hung) {
        b->avr->flash[b->hang_pc] = b->hang_saved[0];
        b->avr->flash[b->hang_pc + 1u] = b->hang_saved[1];
        b->hung = 0;
    }
    if (b->index == COSIM_IMU) {
        apply_adc(c);
    } else {
        c->servo_changed_at = at; /* the reset cleared the timers: outputs off */
        apply_uc_inputs(c);
    }
    rx_byte_t *r = q_front(&b->rx); /* the reset cleared simavr's timers */
    if (r != NULL) {
        wake_at(b, r->start, 0);
    }
    bus_lines(c);
}

static void servo_pulses(const avr_t *avr, uint32_t pulse_ns[4]);

/* An instruction that writes data space (STS, ST, STD; not PUSH): the only ones that
 * reach the timers' registers above 0x5F */
static int is_store(uint16_t op)
{
    return ((op & 0xFE00u) == 0x9200u && (op & 0x000Fu) != 0x000Fu) ||
           (op & 0xD200u) == 0x8200u;
}

/* After each uC instruction: a change of the servo registers is dated by its last write
 * and reported once they have been still for SERVO_SETTLE_CYCLES (cosim_take_servos). */
static void servo_watch(struct cosim *c, board_t *b)
{
    const uint8_t *d = b->avr->data;
    uint64_t ocr = 0, tccr = 0;
    memcpy(&ocr, &d[OCR1A_ADDR], 4);  /* OCR1A OCR1B */
    memcpy((uint8_t *)&ocr + 4, &d[OCR3A_ADDR], 4);
    memcpy(&tccr, &d[TCCR1A_ADDR], 2);
    memcpy((uint8_t *)&tccr + 2, &d[TCCR3A_ADDR], 2);
    uint64_t t = now_of(b);
    if (ocr != c->servo_ocr_key || tccr != c->servo_tccr_key) {
        c->servo_ocr_key = ocr;
        c->servo_tccr_key = tccr;
        c->servo_changed_at = t;
        return;
    }
    if (c->servo_changed_at == NEVER || t - c->servo_changed_at < SERVO_SETTLE_CYCLES) {
        return;
    }
    uint32_t p[4];
    servo_pulses(b->avr, p);
    if (memcmp(p, c->servo_pulse, sizeof p) != 0) {
        cosim_servo_t *e = q_push(&c->servos);
        e->t_ns = ns_of(c->servo_changed_at);
        memcpy(e->pulse_ns, p, sizeof p);
        memcpy(c->servo_pulse, p, sizeof p);
    }
    c->servo_changed_at = NEVER;
}

static void board_step(struct cosim *c, board_t *b)
{
    avr_t *avr = b->avr;
    uint64_t t = b->base + avr->cycle;
    uart_feed(b, t);
    if (b->tw.fire_at <= t) {
        tw_fire(c, b);
    }
    uint32_t pc = avr->pc;
    uint16_t op = (uint16_t)(avr->flash[pc] | (avr->flash[pc + 1u] << 8));
    uint16_t sp = (uint16_t)(avr->data[SPL_ADDR] | (avr->data[SPL_ADDR + 1u] << 8));
    if (sp != 0 && (b->sp_min == 0 || sp < b->sp_min)) {
        b->sp_min = sp;
    }
    if (op == OP_WDR) {
        if (b->last_wdr != NEVER) {
            uint64_t d = t - b->last_wdr;
            if (d > b->loop_max) {
                b->loop_max = d;
            }
            b->loop_sum += d;
            b->loop_n++;
        }
        b->last_wdr = t;
    }
    if (b->nprof) {
        for (int k = 0; k < b->nprof; ++k) {
            profile_t *p = &b->prof[k];
            if (p->active && sp > p->sp_entry) { /* returned: the frame is popped */
                uint64_t d = t - p->t_entry;
                p->active = 0;
                p->calls++;
                p->cycles += d;
                if (d > p->max) {
                    p->max = d;
                }
            }
            if (!p->active && pc == p->addr) {
                p->active = 1;
                p->sp_entry = sp;
                p->t_entry = t;
            }
        }
    }
    avr_cycle_count_t before = avr->cycle;
    int state = avr_run(avr);
    if (avr->cycle < before || (avr->pc == 0 && pc != 0)) { /* the watchdog reset the core */
        board_reset_bookkeeping(c, b, b->base + before, avr->data[MCUSR_ADDR]);
    }
    if (state == cpu_Crashed || state == cpu_Done) {
        b->crashed = 1;
        return;
    }
    if (gpio_key(b) != b->gpio_key) {
        bus_lines(c);
    }
    if (b->index == COSIM_UC && (is_store(op) || c->servo_changed_at != NEVER)) {
        servo_watch(c, b);
    }
}

/* ----------------------------------------------------------------- API --- */

cosim_t *cosim_new(const char *uc_elf, const char *imu_elf, const uint64_t power_on_ns[2],
                   uint32_t host_baud, char *err, size_t errlen)
{
    avr_global_logger_set(quiet_logger);
    cosim_t *c = calloc(1, sizeof *c);
    if (c == NULL) {
        snprintf(err, errlen, "out of memory");
        return NULL;
    }
    c->owner = c->contender = -1;
    c->scl = c->sda = 1;
    c->host_byte_cycles = 10u * (uint64_t)COSIM_HZ / (host_baud ? host_baud : 250000u);
    q_init(&c->setpoints, sizeof(cosim_setpoint_t));
    q_init(&c->resets, sizeof(cosim_reset_t));
    q_init(&c->servos, sizeof(cosim_servo_t));
    c->servo_changed_at = NEVER;
    for (int i = 0; i < COSIM_BLCTRLS; ++i) {
        c->bl[i].hold_clocks = -1;
    }
    const char *elfs[COSIM_BOARDS] = {uc_elf, imu_elf};
    for (int k = 0; k < COSIM_BOARDS; ++k) {
        uint64_t on = power_on_ns ? power_on_ns[k] / NS_PER_CYCLE : 0u;
        if (board_open(c, k, elfs[k], on, err, errlen) != 0) {
            cosim_free(c);
            return NULL;
        }
    }
    for (unsigned ch = 0; ch < 8; ++ch) {
        c->adc_mv[ch] = 2500; /* mid-scale until the caller says otherwise */
    }
    apply_adc(c);
    cosim_set_uc_vbat_mv(c, 16000u);
    return c;
}

void cosim_free(cosim_t *c)
{
    if (c == NULL) {
        return;
    }
    for (int k = 0; k < COSIM_BOARDS; ++k) {
        board_t *b = &c->b[k];
        if (b->avr != NULL) {
            avr_terminate(b->avr);
            free(b->avr);
        }
        free(b->fw.flash);
        free(b->fw.eeprom);
        free(b->rx.data);
        free(b->tx.data);
    }
    free(c->setpoints.data);
    free(c->resets.data);
    free(c->servos.data);
    free(c);
}

int cosim_advance(cosim_t *c, uint64_t t_ns)
{
    uint64_t target = t_ns / NS_PER_CYCLE;
    for (int k = 0; k < COSIM_BOARDS; ++k) {
        wake_at(&c->b[k], target, 2); /* no core sleeps past the caller's time */
    }
    for (;;) {
        board_t *b = NULL;
        uint64_t tb = NEVER;
        for (int k = 0; k < COSIM_BOARDS; ++k) {
            board_t *x = &c->b[k];
            uint64_t tx = now_of(x);
            if (!x->crashed && tx < target && tx < tb) {
                b = x;
                tb = tx;
            }
        }
        if (b == NULL) {
            break;
        }
        if (!b->powered) { /* power-on reset at its time */
            b->powered = 1;
            b->base = b->power_on;
            wake_at(b, target, 2);
            cosim_reset_t *e = q_push(&c->resets);
            e->t_ns = ns_of(b->base);
            e->board = (uint8_t)b->index;
            e->mcusr = b->avr->data[MCUSR_ADDR];
            if (b->index == COSIM_UC) {
                apply_uc_inputs(c);
            }
            bus_lines(c);
            continue;
        }
        /* run the board that is behind until it is SKEW_CYCLES ahead of the other (or at
         * the target): the two clocks never differ by more than that plus an instruction */
        board_t *o = &c->b[1 - b->index];
        uint64_t limit = o->crashed ? target : now_of(o) + SKEW_CYCLES;
        if (limit > target) {
            limit = target;
        }
        if (c->stuck_pending) {
            bus_maybe_stick(c);
            bus_lines(c);
        }
        while (!b->crashed && b->base + b->avr->cycle < limit) {
            board_step(c, b);
        }
    }
    c->now = target;
    for (int k = 0; k < COSIM_BOARDS; ++k) {
        if (c->b[k].crashed) {
            return -1 - k;
        }
    }
    return 0;
}

uint64_t cosim_now_ns(const cosim_t *c)
{
    return ns_of(c->now);
}

void cosim_uart_send(cosim_t *c, int board, const uint8_t *data, size_t n)
{
    board_t *b = &c->b[board];
    uint64_t t = b->line_free > c->now ? b->line_free : c->now;
    if (n > 0 && q_front(&b->rx) == NULL) {
        wake_at(b, t, 0);
    }
    for (size_t i = 0; i < n; ++i) {
        rx_byte_t *r = q_push(&b->rx);
        r->start = t;
        r->byte = data[i];
        t += c->host_byte_cycles;
    }
    b->line_free = t;
}

void cosim_set_adc_mv(cosim_t *c, int channel, uint32_t mv)
{
    if (channel < 0 || channel >= 8) {
        return;
    }
    c->adc_mv[channel] = mv;
    avr_raise_irq(avr_io_getirq(c->b[COSIM_IMU].avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0 + channel),
                  mv);
}

void cosim_set_uc_kill(cosim_t *c, int asserted)
{
    c->uc_kill = asserted != 0;
    apply_uc_inputs(c);
}

/* The uC board's code is round(pack_mv * 1024 / 5000 * 10 / 57) (uc_logic.h); simavr's ADC
 * reads mv * 1023 / 5000, truncated: the pin gets the least millivolts that read it. */
void cosim_set_uc_vbat_mv(cosim_t *c, uint32_t pack_mv)
{
    uint64_t code = ((uint64_t)pack_mv * 10240u + 285000u / 2u) / 285000u;
    if (code > 1023u) {
        code = 1023u;
    }
    c->uc_vbat_pin_mv = (uint32_t)((code * 5000u + 1022u) / 1023u);
    apply_uc_inputs(c);
}

void cosim_set_blctrl_speed(cosim_t *c, int motor, uint8_t code)
{
    if (motor >= 0 && motor < COSIM_BLCTRLS) {
        c->bl[motor].speed = code;
    }
}

void cosim_set_blctrl_fault(cosim_t *c, int motor, int nack, uint32_t stretch_ns,
                            int hold_sda_clocks)
{
    if (motor < 0 || motor >= COSIM_BLCTRLS) {
        return;
    }
    blctrl_t *s = &c->bl[motor];
    s->nack = nack;
    s->stretch = stretch_ns / NS_PER_CYCLE;
    s->hold_clocks = hold_sda_clocks;
    if (hold_sda_clocks >= 0) {
        c->stuck_pending = 1;
        c->stuck_slave = motor;
        bus_maybe_stick(c);
        bus_lines(c);
    } else if (c->stuck_slave == motor && (c->stuck || c->stuck_pending)) {
        c->stuck = c->stuck_pending = 0; /* the BL-Ctrl lets go (e.g. power-cycled) */
        bus_lines(c);
    }
}

void cosim_reset(cosim_t *c, int board)
{
    board_t *b = &c->b[board];
    if (!b->powered) {
        return;
    }
    uint64_t at = now_of(b);
    avr_reset(b->avr);
    b->avr->data[MCUSR_ADDR] = EXTRF; /* as the RESET pin would */
    b->crashed = 0;
    board_reset_bookkeeping(c, b, at, EXTRF);
}

void cosim_hang(cosim_t *c, int board)
{
    board_t *b = &c->b[board];
    if (b->hung || !b->powered) {
        return;
    }
    /* the next instruction becomes "rjmp .-2": interrupts go on, the watchdog is never
     * kicked again; the word comes back at the next reset */
    b->hang_pc = b->avr->pc;
    b->hang_saved[0] = b->avr->flash[b->hang_pc];
    b->hang_saved[1] = b->avr->flash[b->hang_pc + 1u];
    b->avr->flash[b->hang_pc] = 0xFFu;
    b->avr->flash[b->hang_pc + 1u] = 0xCFu;
    b->hung = 1;
}

size_t cosim_take_uart(cosim_t *c, int board, cosim_byte_t *out, size_t cap)
{
    return q_take(&c->b[board].tx, out, cap);
}

size_t cosim_take_setpoints(cosim_t *c, cosim_setpoint_t *out, size_t cap)
{
    return q_take(&c->setpoints, out, cap);
}

size_t cosim_take_resets(cosim_t *c, cosim_reset_t *out, size_t cap)
{
    return q_take(&c->resets, out, cap);
}

size_t cosim_take_servos(cosim_t *c, cosim_servo_t *out, size_t cap)
{
    return q_take(&c->servos, out, cap);
}

static uint16_t reg16(const avr_t *avr, unsigned addr)
{
    return (uint16_t)(avr->data[addr] | (avr->data[addr + 1u] << 8));
}

static uint32_t prescale(uint8_t tccrb)
{
    static const uint32_t div[8] = {0, 1, 8, 64, 256, 1024, 0, 0};
    return div[tccrb & 7u];
}

static void servo_pulses(const avr_t *avr, uint32_t pulse_ns[4])
{
    struct {
        unsigned tccra, tccrb, ocr;
        uint8_t com;
    } ch[4] = {{TCCR1A_ADDR, TCCR1B_ADDR, OCR1A_ADDR, 0x80u}, /* COM1A1 */
               {TCCR1A_ADDR, TCCR1B_ADDR, OCR1B_ADDR, 0x20u}, /* COM1B1 */
               {TCCR3A_ADDR, TCCR3B_ADDR, OCR3A_ADDR, 0x80u},
               {TCCR3A_ADDR, TCCR3B_ADDR, OCR3B_ADDR, 0x20u}};
    for (int i = 0; i < 4; ++i) {
        uint32_t ps = prescale(avr->data[ch[i].tccrb]);
        int on = ps && (avr->data[ch[i].tccra] & ch[i].com);
        /* fast PWM, non-inverting: high for OCR + 1 timer counts */
        uint64_t counts = (uint64_t)reg16(avr, ch[i].ocr) + 1u;
        pulse_ns[i] = on ? (uint32_t)(counts * ps * NS_PER_CYCLE) : 0u;
    }
}

void cosim_servo_pulse_ns(const cosim_t *c, uint32_t pulse_ns[4], uint32_t *period_ns)
{
    const avr_t *avr = c->b[COSIM_UC].avr;
    servo_pulses(avr, pulse_ns);
    if (period_ns != NULL) {
        uint32_t ps = prescale(avr->data[TCCR1B_ADDR]);
        *period_ns = (uint32_t)(((uint64_t)reg16(avr, ICR1_ADDR) + 1u) * ps * NS_PER_CYCLE);
    }
}

/* Per board, then the bus's (the same on both boards). */
static const char *const stat_names[] = {
    "cycles",      "resets",         "wdt_resets",      "loop_n",       "loop_max_cycles",
    "loop_sum_cycles", "uart_byte_cycles", "rx_lost",   "twi_starts",   "twi_arb_lost",
    "twi_abandoned", "crashed",      "bus_contests",    "bus_gpio_stops", "bus_gpio_clocks",
    "bus_stuck",   "blctrl_writes",  "blctrl_reads",    "stack_max_bytes",
};

size_t cosim_stat_count(void)
{
    return sizeof stat_names / sizeof stat_names[0];
}

const char *cosim_stat_name(size_t i)
{
    return i < cosim_stat_count() ? stat_names[i] : NULL;
}

void cosim_stats(const cosim_t *c, int board, uint64_t *out)
{
    const board_t *b = &c->b[board];
    uint64_t writes = 0, reads = 0;
    for (int i = 0; i < COSIM_BLCTRLS; ++i) {
        writes += c->bl[i].writes;
        reads += c->bl[i].reads;
    }
    uint64_t v[] = {
        now_of(b),       b->resets,       b->wdt_resets,      b->loop_n,        b->loop_max,
        b->loop_sum,     b->byte_cycles,  b->rx_lost,         b->twi_starts,    b->twi_arb_lost,
        b->twi_abandoned, (uint64_t)b->crashed, c->contests,  c->gpio_stops,    c->gpio_clocks,
        (uint64_t)c->stuck, writes,       reads,
        b->sp_min ? (uint64_t)(b->avr->ramend - b->sp_min) : 0u,
    };
    _Static_assert(sizeof v / sizeof v[0] == sizeof stat_names / sizeof stat_names[0],
                   "one name per counter");
    memcpy(out, v, sizeof v);
}

int cosim_profile(cosim_t *c, int board, const char *symbol)
{
    board_t *b = &c->b[board];
    if (b->nprof >= MAX_PROFILES) {
        return -1;
    }
    for (uint32_t i = 0; i < b->fw.symbolcount; ++i) {
        if (strcmp(b->fw.symbol[i]->symbol, symbol) == 0 && b->fw.symbol[i]->addr < 0x800000u) {
            profile_t *p = &b->prof[b->nprof];
            memset(p, 0, sizeof *p);
            p->addr = b->fw.symbol[i]->addr;
            return b->nprof++;
        }
    }
    return -1;
}

void cosim_profile_get(const cosim_t *c, int board, int slot, uint64_t *calls, uint64_t *cycles,
                       uint64_t *max_cycles)
{
    const profile_t *p = &c->b[board].prof[slot];
    *calls = p->calls;
    *cycles = p->cycles;
    *max_cycles = p->max;
}
