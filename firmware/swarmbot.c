/* SwarmBot robot firmware: the receiver of docs/protocol.md on an ATtiny85 (Adafruit Trinket, 8 MHz RC clock).

   The comparator's output on PB2 raises INT0 on every change; the interrupt stamps the edge with the robot's
   own clock (Timer0, 8 us a count) into a small queue. The main loop takes edges in order and runs the same
   receiver as the Python model (services/arena/firmware.py): hunt for the header 1; fit the eye centre C, the
   bit period P and the front end's edge asymmetry a to the frame's edges (weighted least squares with the period's
   prior, in integers: the model's fit_fixed);
   sample each slot at C + kP; slot 1 must be 0; parity; show the checksum colour and wait, on its own clock, a
   bounded time for the ACK; with it drive for the duration (LED yellow), without it discard. A 1 ms tick
   (Timer0 compare A) times the samples, the ACK wait, the motion, the servo pulses and the status pulse
   (1 s in 5 s); between ticks and edges the CPU sleeps.

   The streamed setpoint layout (STREAMED): no ACK; a frame whose CRC-8 checks and that was due (its header rose
   where the frame before ended, or after an idle line) runs at once for its hold, replacing what ran; the bit
   period's prior is carried over from the last checked frame (the model's rules: services/arena/firmware.py).

   Decisions are also written to GPIOR0..2 (a trace for the simulator; three cycles, nothing on the pins). The frame
   word holds 16 slots from WORD_BASE: a longer frame's CRC and trailer are checked as they are sampled. */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/pgmspace.h>
#include <avr/sleep.h>
#include <stdint.h>
#include <util/delay_basic.h>

#include "config.h"
#include "link_gen.h"

/* DUAL (a receiver of the stream's setpoints and stop-and-wait commands, told apart by slot 1: a setpoint's header
   1 0, a command's 1 1 0): the setpoint layout's defines as they are, the command layout's as CMD_* (its positions in
   the setpoint's frame word); K(x) is this frame's, C_(x) the command layout's */
#ifdef DUAL
#define C_(x) CMD_##x
#define K(x) (is_cmd ? CMD_##x : x)
#define FIELD_SEQ_POS CMD_FIELD_SEQ_POS
#define HAS_ACK 1
#else
#define C_(x) x
#define K(x) (x)
#ifndef STREAMED
#define HAS_ACK 1
#endif
#endif

/* ------------------------------------------------------------------ the trace (GPIOR2:GPIOR1 = frame word) */
enum { EV_DECODED = 1, EV_EXECUTED = 2, EV_DISCARDED = 3, EV_FINISHED = 4, EV_REPEAT = 5, EV_SETPOINT = 6 };
enum { WHY_GLITCH = 0, WHY_HEADER_SLOT = 1, WHY_BAD_HEADER = 2, WHY_PARITY = 3, WHY_NO_ACK = 4, WHY_NO_DATA = 5,
       WHY_CRC = 6, WHY_TRAILER = 7, WHY_UNSYNC = 8, WHY_DONE = 0, WHY_REPLACED = 1 };

typedef uint16_t frame_t;
#ifdef PROBE
enum { PROBE_BEGIN = 0xf8, PROBE_END = 0xf0, PROBE_FIT_BEGIN = 0xe8, PROBE_FIT_END = 0xe0 };   /* trace kind 0: no
                                                                                       event; -DPROBE only */
#endif

static __attribute__((noinline)) void trace_ev(uint8_t ev, frame_t word)   /* not inlined: 15 uses */
{
    GPIOR1 = (uint8_t)word;
    GPIOR2 = (uint8_t)(word >> 8);
    GPIOR0 = ev;
}
#define trace(kind, why, word) trace_ev((uint8_t)((kind) | ((why) << 3)), word)

/* ------------------------------------------------------------------ the clock */
static volatile uint32_t tick_counts;      /* Timer0 counts at the last tick */
static volatile uint16_t status_ms;        /* ms into the status period */
static volatile uint8_t ticked;

#define EDGE_QUEUE 8
static volatile uint32_t edge_t[EDGE_QUEUE];
static volatile uint8_t edge_level[EDGE_QUEUE];
static volatile uint8_t edge_head, edge_tail;

/* servos: each pulse ends 1000 us + cnt counts + rem us after it began; the 20 ms frame counter; a request to
   start a frame at the next tick (a new motion shows on the wheels within a few ms) */
static volatile uint8_t servo_cnt[2], servo_rem[2];
static volatile uint8_t servo_late[2];      /* counts the pulse began after its tick (another interrupt first) */
static volatile uint8_t servo_ms, servo_restart, servo_pin, servo_spin;
static volatile uint8_t servo_at;           /* compare B's count for the pulse's end (servo_pin: the pin; 0: none) */
static volatile uint8_t servo_end;          /* the count the pulse ends on: compare B comes SERVO_EARLY before it */
#define SERVO_EARLY 3                       /* counts: another interrupt or a cli of up to 24 us before the end does
                                               not stretch the pulse (one of 17 us flipped a setpoint level) */
static volatile uint8_t wake_armed;         /* compare B is set to wake the main loop for a sample first */

static inline void spin_us(uint8_t us)
{
    if (us)
        _delay_loop_2((uint16_t)us * (F_CPU / 4000000UL));   /* 4 cycles an iteration */
}

/* compare B: the end of a servo pulse, or a wake for a sample due before the next tick (then, with a pulse to end
   in this ms, it is set on to the pulse's end) */
ISR(TIMER0_COMPB_vect)
{
    if (wake_armed) {
        wake_armed = 0;
        if (servo_pin) {
            OCR0B = servo_at;
            return;
        }
    } else {
        uint8_t at = servo_at, span = (uint8_t)(servo_end - at);
        while ((uint8_t)(TCNT0 - at) < span)
            ;                               /* to the end's count (not past a wrap, if this came that late) */
        spin_us(servo_spin);
        PORTB &= ~servo_pin;
        servo_pin = 0;
    }
    TIMSK &= ~_BV(OCIE0B);
}

ISR(TIMER0_COMPA_vect)
{
    uint8_t s = servo_ms;
    if (s < 4) {
        uint8_t k = s >> 1, pin = k ? _BV(PIN_SERVO_RIGHT) : _BV(PIN_SERVO_LEFT);
        if (!(s & 1)) {
            PORTB |= pin;                   /* the pulse begins */
            servo_late[k] = TCNT0;
        } else {                            /* and ends in this ms, as much later as it began */
            uint8_t cnt = servo_cnt[k] + servo_late[k], rem = servo_rem[k];
            if (cnt > COUNTS_PER_MS - 1) {  /* past the ms: the last count, and the rest spun */
                rem += (uint8_t)((cnt - (COUNTS_PER_MS - 1)) * US_PER_COUNT);
                cnt = COUNTS_PER_MS - 1;
            }
            if (cnt < 4) {                  /* too near the tick for compare B: end it here, less the counts this
                                               interrupt came late */
                int16_t us = (int16_t)((cnt - TCNT0) * US_PER_COUNT + rem - SERVO_TICK_LATENCY_US);
                spin_us(us > 0 ? (uint8_t)us : 0);
                PORTB &= ~pin;
            } else {
                servo_pin = pin;
                servo_spin = rem;
                servo_end = cnt;
                servo_at = cnt > SERVO_EARLY ? cnt - SERVO_EARLY : 1;
                wake_armed = 0;
                OCR0B = servo_at;
                TIFR = _BV(OCF0B);
                TIMSK |= _BV(OCIE0B);
            }
        }
    }
    tick_counts += COUNTS_PER_MS;
    if (++s >= SERVO_PERIOD_MS || (servo_restart && s > 4 && s < SERVO_PERIOD_MS - 1)) {
        s = 0;
        servo_restart = 0;
    }
    servo_ms = s;
    if (++status_ms >= STATUS_PERIOD_MS)
        status_ms = 0;
    ticked = 1;
}

/* the robot's clock in counts; call with interrupts off */
static uint32_t now_counts(void)
{
    uint8_t c = TCNT0;
    uint32_t t = tick_counts;
    if ((TIFR & _BV(OCF0A)) && c < COUNTS_PER_MS / 2)   /* the tick is due but its interrupt has not run */
        t += COUNTS_PER_MS;
    return t + c;
}

ISR(INT0_vect)
{
    uint8_t h = edge_head, n = (uint8_t)((h + 1) % EDGE_QUEUE);
    uint8_t level = (PINB >> PIN_COMPARATOR) & 1;
    if (n == edge_tail)
        return;                             /* full: cannot happen at 60 bps (8 edges in under 2 ms) */
    edge_t[h] = now_counts();
    edge_level[h] = level;
    edge_head = n;
}

/* ------------------------------------------------------------------ the LED (WS2812b, 8 MHz, 10 cycles a bit) */

static void ws2812_send(const uint8_t *rgb)
{
    uint8_t grb[3] = {rgb[1], rgb[0], rgb[2]};
    uint8_t sreg = SREG;
    cli();
    uint8_t hi = PORTB | _BV(PIN_LED), lo = PORTB & ~_BV(PIN_LED);
    for (uint8_t i = 0; i < 3; i++) {
        uint8_t byte = grb[i], bits;
        asm volatile(
            "   ldi  %[bits], 8      \n"
            "1: out  %[port], %[hi]  \n"    /* 0: high */
            "   nop                  \n"    /* 1 */
            "   sbrs %[byte], 7      \n"    /* 2 */
            "   out  %[port], %[lo]  \n"    /* 3: a 0 is high for 3 cycles (375 ns) */
            "   lsl  %[byte]         \n"    /* 4 */
            "   nop                  \n"    /* 5 */
            "   out  %[port], %[lo]  \n"    /* 6: a 1 is high for 6 cycles (750 ns) */
            "   dec  %[bits]         \n"    /* 7 */
            "   brne 1b              \n"    /* 8, 9 */
            : [byte] "+r"(byte), [bits] "=&d"(bits)
            : [port] "I"(_SFR_IO_ADDR(PORTB)), [hi] "r"(hi), [lo] "r"(lo));
    }
    SREG = sreg;
}

/* what the LED shows, by the value led_wanted gives: a checksum colour 0..3, or one of these (one table) */
enum { LED_ACTION = 4, LED_STATUS, LED_LOW_BATTERY, LED_OFF, LED_UNKNOWN };
static const struct { uint8_t checksum[4][3], action[3], status[3], low_battery[3], off[3]; } RGB PROGMEM = {
    CHECKSUM_RGB, STATUS_RGB_DOING_ACTION, STATUS_RGB_IDLE, STATUS_RGB_LOW_BATTERY, {0, 0, 0}};   /* 3 B each, in
                                                                                                 that order */

/* ------------------------------------------------------------------ the receiver */
enum { HUNT, FRAME, WAIT_LOW, ACK_LOW, ACK_HIGH };   /* the ACK wait last: state >= ACK_LOW */

#define PN_COUNTS ((int32_t)(FIT_PN_F >> FIT_F))                  /* the nominal bit period, counts (floor) */

static uint8_t state = HUNT;
static uint8_t line;                        /* the comparator's level after the last edge taken */
static uint32_t origin;                     /* the header's rising edge: frame times count from it */
static frame_t word;                        /* the slots sampled so far, slot k = bit k - WORD_BASE */
#if CHECK_CRC8
static uint8_t crc;                         /* the CRC register over the covered and check slots so far */
#endif
static uint8_t nbits, nedges;
#ifdef DUAL
static uint8_t is_cmd;                      /* the frame is a command's (slot 1 read 1) */
static uint8_t cmd_moving;                  /* a command drives until cmd_end, over the stream's setpoint */
static uint32_t cmd_end;
static int16_t sp_us[2];                    /* the setpoint's servo offsets: it resumes after the command */
#endif
/* the fit's sums per rises (0) and falls (1): edges, sum h, sum h^2, sum r, sum h r, with h = 2j - 1 (j the edge's
   boundary) and the residual r = 2y - h FIT_PREF (y: counts after origin) */
struct group { uint8_t n; int32_t shh, shr, v[4]; };   /* v: the fit's X, W, sum r and sum h (the terms the fit
                                                          weights by the other group's n, in a loop) */
enum { VX, VW, VSR, VSH };
static struct group grp[2];
static int32_t ppd;                         /* FIT_RPN (the prior - FIT_PREF), this frame's */
static int32_t fc, fp;                      /* the fit: eye centre of slot 0, bit period; counts x 2^FIT_F */
static int32_t c0x2;                        /* twice the centre of the header 1, counts: set at the header's fall,
                                               which every frame that ends has (its slot 1 or 2 is read 0) */
static uint32_t sample_t;                   /* the next sample's time (origin + C + kP), counts */
static uint32_t deadline;                   /* the ACK wait's end, counts */
static uint8_t checksum;
#ifdef STREAMED
static int32_t pprior = FIT_PN_F;           /* the bit period's prior (x 2^FIT_F): the last checked frame's period */
static uint8_t due;                         /* the frame being received began where a frame was due */
static uint8_t have_next;
static uint32_t next_rise;                  /* the last frame's trailer sample: the next due header rises within a
                                               slot after it */
/* when the line last went low (the end of the last 1); at reset as if long ago: the first frame is due */
static uint32_t last_high = (uint32_t)-(FIT_IDLE + 1);
static uint8_t sp_counter;                  /* the running setpoint's counter: its colour */
static uint16_t sp_data;                    /* the running setpoint's data slots, as meant (a repeat: the same,
                                               while it runs) */
#else
#define pprior FIT_PN_F
#endif

static uint8_t moving;
static uint32_t motion_end;                 /* the yellow confirmation and the motion end here */
static uint8_t low_battery;
#ifdef FIELD_SEQ_POS
static uint8_t last_seq = 0xff;             /* the seq of the last command executed; none after reset */
static uint8_t confirming;                  /* a repeat's yellow, until its ACK wait would have ended */
static uint32_t confirm_end;
#endif

/* x k, by shift and add over k's bits (the ATtiny85 has no multiplier; libgcc's 32-bit multiply runs over the
   wider operand): k is at most 11 bits here, so under 170 cycles */
static int32_t mulk(int32_t x, uint16_t k)
{
    int32_t acc = 0;
    while (k) {
        if (k & 1)
            acc += x;
        x <<= 1;
        k >>= 1;
    }
    return acc;
}

static int32_t mulks(int32_t x, int16_t k)
{
    return k < 0 ? -mulk(x, (uint16_t)-k) : mulk(x, (uint16_t)k);
}

/* floor(n / d) for 0 < d < 2^15: a long division of n's magnitude (of ~n = -n - 1 for n < 0, the quotient then ~q,
   the floor), 32 steps with a 16-bit remainder; libgcc's 32-bit division took 134 B */
#if 4 * (FIT_EDGES_MAX / 2) * (FIT_EDGES_MAX / 2) >= 1024   /* and n_r n_f fits a byte */
#error "the fit's n_r n_f must fit a byte, its divisor 4 n_r n_f under 2^15"
#endif
static int32_t fdiv32(int32_t n, uint16_t d)
{
    uint8_t neg = n < 0;
    uint32_t m = (uint32_t)(neg ? ~n : n);
    uint16_t rem = 0;
    for (uint8_t i = 32; i; i--) {          /* m's bits shift out at the top, the quotient's in at the bottom */
        uint8_t top = (int32_t)m < 0;      /* a sign test: m >> 31 is a 32-bit shift on the AVR */
        m <<= 1;
        rem = (uint16_t)((rem << 1) | top);
        if (rem >= d) {
            rem -= d;
            m |= 1;
        }
    }
    return neg ? ~(int32_t)m : (int32_t)m;
}

/* floor((num 2^(FIT_RQ + FIT_F) + e) / den) for den in (0, 2^30), clamped to FIT_D_LO_F..FIT_D_HI_F: n = num 2^S + e
   (S = FIT_RQ + FIT_F) as H 2^FIT_QB + L, 0 <= L < 2^FIT_QB, in 32 bits (FitConstants checks the bounds); for n < 0
   the division is of ~n = -n - 1 and the quotient ~q' = -q' - 1, the floor. A quotient of FIT_QB bits or more
   (H >= den) is clamped; else a long division of FIT_QB steps. */
#define FIT_S (FIT_RQ + FIT_F)
#if FIT_QB > 15
#error "the period's correction is an int16_t quotient of FIT_QB bits"
#endif
#define QB_MASK ((1L << FIT_QB) - 1)
static int32_t period_correction(int32_t num, int32_t e, int32_t den)
{
#if FIT_S >= FIT_QB
    int32_t hq = (int32_t)((uint32_t)num << (FIT_S - FIT_QB)) + (e >> FIT_QB);
    uint16_t lq = (uint16_t)(e & QB_MASK);
#else
    int32_t t = ((num & ((1L << (FIT_QB - FIT_S)) - 1)) << FIT_S) + e;
    int32_t hq = (num >> (FIT_QB - FIT_S)) + (t >> FIT_QB);
    uint16_t lq = (uint16_t)(t & QB_MASK);
#endif
    uint8_t neg = hq < 0;
    if (neg) {
        hq = ~hq;
        lq ^= QB_MASK;
    }
    if (hq >= den)
        return neg ? FIT_D_LO_F : FIT_D_HI_F;
    uint32_t rem = (uint32_t)hq;
    int16_t q = 0;
    lq <<= 16 - FIT_QB;                     /* top-aligned: its next bit is the sign */
    for (uint8_t i = FIT_QB; i; i--) {      /* rem < den < 2^30: 2 rem + 1 fits */
        uint8_t top = (int16_t)lq < 0;
        lq <<= 1;
        rem = (rem << 1) | top;
        q <<= 1;
        if (rem >= (uint32_t)den) {
            rem -= den;
            q |= 1;
        }
    }
    int32_t d = neg ? ~(int32_t)q : q;
    return d < FIT_D_LO_F ? FIT_D_LO_F : d > FIT_D_HI_F ? FIT_D_HI_F : d;
}

/* the least-squares fit of y = C + (j - 1/2) P + s a to the edges, with the period's prior, in integers: the
   model's fit_fixed (services/arena/firmware.py), quotient for quotient, at a rise. The rises' line u + hP/2 and the
   falls' v + hP/2 share P = FIT_PREF + d; C = (u + v) / 2. */
static void fit(void)
{
    int32_t a[4];                           /* n_f X_r + n_r X_f, the same of W, sum r and sum h */
    for (uint8_t i = 0; i < 4; i++)
        a[i] = mulk(grp[0].v[i], grp[1].n) + mulk(grp[1].v[i], grp[0].n);
    uint8_t pi = (uint8_t)mulk(grp[0].n, grp[1].n);   /* n_r n_f <= (FIT_EDGES_MAX / 2)^2 */
    int32_t d = period_correction(a[VX], mulk(ppd, pi), (a[VW] << FIT_RQ) + mulk(FIT_RPN, pi));
    fc = fdiv32((a[VSR] << FIT_F) - mulks(d, (int16_t)a[VSH]), (uint16_t)(4 * pi));
    fp = (FIT_PREF << FIT_F) + d;
}

/* an edge at y (s = +1 fall, -1 rise) into the fit's sums, at the boundary before the slot sampled next (edges come
   at most one a slot, samples mid-slot). The header's rise alone gives C = P / 2, P the prior, its fall C = y / 2
   (the fit's own answers for them); after them every rise refits (once a pulse, and the rise's sample is half a slot
   on, where a fall's comes a front end's fall delay sooner). */
static void add_edge(int32_t y, int8_t s)
{
    if (++nedges > FIT_EDGES_MAX)
        return;                             /* a clean frame has at most 26 edges: the fit stays */
    int8_t h = (int8_t)(2 * nbits - 1);
    int32_t r32 = 2 * y - mulks(FIT_PREF, h);
    int16_t r = (int16_t)(r32 > FIT_RMAX ? FIT_RMAX : r32 < -FIT_RMAX ? -FIT_RMAX : r32);
    struct group *g = &grp[s > 0];
    g->n++;
    g->v[VSH] += h;
    g->shh += mulks(h, h);
    g->v[VSR] += r;
    g->shr += mulks(r, h);
    int16_t sh = (int16_t)g->v[VSH];
    g->v[VW] = mulk(g->shh, g->n) - mulks(sh, sh);
    g->v[VX] = mulk(g->shr, g->n) - mulks(g->v[VSR], sh);
    if (nedges == 1) {
        ppd = mulk(pprior - (FIT_PREF << FIT_F), FIT_RPN);
        fc = pprior >> 1;
        fp = pprior;
    } else if (nedges == 2) {
        fc = y << (FIT_F - 1);
#if HEADER_LEN > 2
        fc >>= 1;                           /* the header's 1 1 (motion8crc) ends at y */
#elif defined(DUAL)
        if (nbits == 2)
            fc >>= 1;
#endif
    } else if (s < 0) {
#ifdef PROBE
        GPIOR0 = PROBE_FIT_BEGIN;
#endif
        fit();
#ifdef PROBE
        GPIOR0 = PROBE_FIT_END;
#endif
    }
}

static void schedule_sample(void)
{
    sample_t = origin + (uint32_t)((fc + mulk(fp, nbits)) >> FIT_F);
}

/* not inlined: 50 B a use */
static __attribute__((noinline, unused)) uint8_t parity16(frame_t x)
{
    x ^= x >> 8;
    x ^= x >> 4;
    x ^= x >> 2;
    x ^= x >> 1;
    return x & 1;
}

static inline uint8_t field(uint8_t pos, uint8_t width)
{
    return (uint8_t)((word >> pos) & ((1u << width) - 1));
}

static uint8_t check_ok(void)
{
#if CHECK_CRC8
    return crc == 0;
#else
    return !parity16(word & (PARITY_MASK | ((frame_t)1 << (FRAME_SLOTS - 1))));
#endif
}

#ifdef STREAMED
static void run_setpoint(uint32_t t);
#endif

static uint8_t discard(uint8_t why)
{
    trace(EV_DISCARDED, why, word);
    state = line ? WAIT_LOW : HUNT;
    return 0;
}

static uint8_t frame_ok(void)
{
#if WORD_BASE == 0
    if ((word & ((1u << HEADER_LEN) - 1)) != HEADER_BITS)
        return discard(WHY_BAD_HEADER);
#endif
    if (!check_ok())
        return discard(CHECK_CRC8 ? WHY_CRC : WHY_PARITY);
#ifdef TRAILER_BIT
    if (line != K(TRAILER_BIT))             /* the trailer is the last slot: the one just sampled */
        return discard(WHY_TRAILER);
#endif
    if (!(word & K(DATA_MASK)))            /* never sent: a light held on, or a lone flash, through the front end */
        return discard(WHY_NO_DATA);
    return 1;
}

static void end_frame(uint32_t t)
{
#ifdef STREAMED
#ifdef DUAL
    if (!is_cmd)
#endif
    {
        /* the next frame is due where this one's trailer ends, if this one was due or checks */
        uint8_t ok = frame_ok();
        next_rise = sample_t;
        have_next = ok || due;
        if (!ok)
            return;
        pprior = fp;
        if (!due) {
            discard(WHY_UNSYNC);
            return;
        }
        run_setpoint(t);
        state = line ? WAIT_LOW : HUNT;
        return;
    }
#endif
#ifdef HAS_ACK                              /* a command (the dual's is_cmd): its checksum colour, the ACK wait */
    (void)t;
    if (!frame_ok())
        return;
    checksum = parity16(word & C_(CHECKSUM_MASK0)) | (uint8_t)(parity16(word & C_(CHECKSUM_MASK1)) << 1);
    deadline = origin + (uint32_t)((c0x2 + C_(FIT_ACK_SPAN2)) >> 1);
    trace(EV_DECODED, 0, word);
    state = line ? ACK_LOW : ACK_HIGH;
#endif
}


static void take_sample(uint32_t t)
{
    uint8_t k = nbits;
    if ((uint8_t)(k - WORD_BASE) < 16)
        word |= (frame_t)line << (k - WORD_BASE);
#if CHECK_CRC8
    /* the CRC-8 (swarmlight.link.crc8) run over the covered slots and on through the check: a frame whose check is
       the covered slots' CRC leaves the register at 0 (no final XOR) */
    if ((uint8_t)(k - K(COVERED_POS)) < K(COVERED_LEN) + 8) {
        uint8_t fb = (uint8_t)((crc >> 7) ^ line);
        crc = (uint8_t)(crc << 1);
        if (fb)
            crc ^= K(CRC_POLY);
    }
#endif
    nbits++;
#ifdef DUAL
    if (nbits == 2 && line) {               /* 1 1: a command's header; the stream's next frame is not due */
        is_cmd = 1;
        have_next = 0;
    }
    if (nbits == 3 && is_cmd && line) {     /* its 0 */
#elif HEADER_LEN == 2
    if (nbits == 2 && line != ((HEADER_BITS >> 1) & 1)) {
#else                                       /* 1 1 0 (motion8crc): slots 1 and 2 as sampled */
    if ((uint8_t)(nbits - 2) < 2 && line != (nbits == 2)) {
#endif
        trace(EV_DISCARDED, WHY_HEADER_SLOT, word);
#ifdef STREAMED
        have_next = 0;                      /* the next frame is not due: it locks the robot on again */
#endif
        state = WAIT_LOW;
        return;
    }
    if (nbits == K(FRAME_SLOTS)) {
        end_frame(t);
        return;
    }
    schedule_sample();
}

#ifdef HAS_ACK
static const int8_t LEFT[] PROGMEM = C_(LEFT_TABLE);
static const int8_t RIGHT[] PROGMEM = C_(RIGHT_TABLE);
#endif

/* each wheel's pulse: SERVO_STOP_US + left_us, SERVO_STOP_US - right_us */
static void set_servos_us(int16_t left_us, int16_t right_us)
{
    uint16_t r[2] = {(uint16_t)(SERVO_STOP_US - 1000 + left_us), (uint16_t)(SERVO_STOP_US - 1000 - right_us)};
    cli();
    for (uint8_t k = 0; k < 2; k++) {
        uint16_t x = r[k] >= 4 * US_PER_COUNT + SERVO_LATENCY_US ? r[k] - SERVO_LATENCY_US : r[k];
        servo_cnt[k] = (uint8_t)(x / US_PER_COUNT);
        servo_rem[k] = (uint8_t)(x % US_PER_COUNT);
    }
    servo_restart = 1;
    sei();
}

static void set_servos(int8_t left, int8_t right)
{
    set_servos_us((int16_t)(SERVO_US_PER_SPEED * left), (int16_t)(SERVO_US_PER_SPEED * right));
}

#ifdef DUAL
/* the wheels as the stream's setpoint has them: its levels while it runs (moving), else stopped */
static void setpoint_wheels(void)
{
    if (!moving)
        sp_us[0] = sp_us[1] = 0;
    set_servos_us(sp_us[0], sp_us[1]);
}
#endif

#ifdef STREAMED
static const uint32_t HOLDS[] PROGMEM = HOLDS_COUNTS;   /* counts: no 32-bit multiply */

/* a level L of SETPOINT_MAX drives the wheel as command speed L * MAX_SPEED / SETPOINT_MAX would: the pulse's
   offset in us, by the wheel field's value (the generator's table of levels, the same for both wheels) */
#define LEVEL_US(L) ((L) * SERVO_US_PER_SPEED * MAX_SPEED / SETPOINT_MAX)
static const int16_t WHEEL_US[] PROGMEM = WHEEL_US_TABLE;
#define level_us(x) ((int16_t)pgm_read_word(&WHEEL_US[x]))

static void run_setpoint(uint32_t t)
{
    frame_t w = word;                       /* slots from WORD_BASE (the header's end) */
    if ((w >> (FIELD_INVERT_POS - WORD_BASE)) & 1)
        w ^= SETPOINT_DATA_SLOTS;           /* the line code: the data slots were sent inverted */
    uint16_t data = w & SETPOINT_DATA_SLOTS;
    uint8_t repeat = moving && data == sp_data;
#ifdef DUAL
    if (!repeat) {
        sp_us[0] = level_us((w >> (LEFT_POS - WORD_BASE)) & ((1u << LEFT_WIDTH) - 1));
        sp_us[1] = level_us((w >> (RIGHT_POS - WORD_BASE)) & ((1u << RIGHT_WIDTH) - 1));
        if (!cmd_moving) {                  /* a command drives: the setpoint waits behind it, its hold running */
            if (moving)
                trace(EV_FINISHED, WHY_REPLACED, 0);
            set_servos_us(sp_us[0], sp_us[1]);
        }
    }
#else
    if (moving && !repeat)
        trace(EV_FINISHED, WHY_REPLACED, 0);
    if (!repeat)
        set_servos_us(level_us((w >> (LEFT_POS - WORD_BASE)) & ((1u << LEFT_WIDTH) - 1)),
                      level_us((w >> (RIGHT_POS - WORD_BASE)) & ((1u << RIGHT_WIDTH) - 1)));
#endif
    sp_data = data;
    sp_counter = (uint8_t)((w >> (FIELD_COUNTER_POS - WORD_BASE)) & ((1u << FIELD_COUNTER_WIDTH) - 1));
    moving = 1;
    motion_end = t + pgm_read_dword(&HOLDS[(w >> (FIELD_HOLD_POS - WORD_BASE)) & ((1u << FIELD_HOLD_WIDTH) - 1)]);
    trace(EV_SETPOINT, repeat, word);
}
#endif
#ifdef HAS_ACK
static const uint32_t DURATIONS[] PROGMEM = C_(DURATIONS_COUNTS);   /* counts */

static void execute(uint32_t t)
{
    uint32_t counts = pgm_read_dword(&DURATIONS[field(C_(FIELD_DURATION_POS), C_(FIELD_DURATION_WIDTH))]);
#ifdef FIELD_SEQ_POS
    uint8_t seq = field(FIELD_SEQ_POS, C_(FIELD_SEQ_WIDTH));
    if (seq == last_seq) {                  /* a repeat of the command executed last: confirm, do not drive */
        trace(EV_REPEAT, 0, word);
        confirming = 1;
        confirm_end = deadline;
        state = WAIT_LOW;
        return;
    }
    last_seq = seq;
#endif
#ifdef DUAL
    if (moving || cmd_moving)
        trace(EV_FINISHED, WHY_REPLACED, 0);
    cmd_moving = 1;
    cmd_end = t + counts;                   /* the stream's setpoint (moving) holds on behind it */
#else
    if (moving)
        trace(EV_FINISHED, WHY_REPLACED, 0);
    moving = 1;
    motion_end = t + counts;
#endif
    set_servos((int8_t)pgm_read_byte(&LEFT[field(C_(LEFT_POS), C_(LEFT_WIDTH))]),
               (int8_t)pgm_read_byte(&RIGHT[field(C_(RIGHT_POS), C_(RIGHT_WIDTH))]));
    trace(EV_EXECUTED, 0, word);
    state = WAIT_LOW;
}
#endif

/* everything due by time t (samples, the ACK deadline, the motion's end), with the line as it was */
static void advance(uint32_t t)
{
#ifdef DUAL
    if (cmd_moving && (int32_t)(t - cmd_end) >= 0) {
        cmd_moving = 0;
        trace(EV_FINISHED, WHY_DONE, 0);
        if ((int32_t)(motion_end - cmd_end) <= 0)
            moving = 0;                     /* the setpoint's hold ran out behind the command */
        setpoint_wheels();                  /* else it resumes */
    }
#endif
    if (moving && (int32_t)(t - motion_end) >= 0) {
        moving = 0;
#ifdef DUAL
        if (!cmd_moving)
            setpoint_wheels();
#else
        set_servos(0, 0);
#endif
        trace(EV_FINISHED, WHY_DONE, 0);
    }
#ifdef FIELD_SEQ_POS
    if (confirming && (int32_t)(t - confirm_end) >= 0)
        confirming = 0;
#endif
    while (state == FRAME && (int32_t)(t - sample_t) >= 0)
        take_sample(t);
    if (state >= ACK_LOW && (int32_t)(t - deadline) >= 0) {
        trace(EV_DISCARDED, WHY_NO_ACK, word);
        state = line ? WAIT_LOW : HUNT;
    }
}

static void on_edge(uint32_t t, uint8_t level)
{
    advance(t);
    if (level == line)
        return;                             /* two changes inside the interrupt's latency */
    line = level;
#ifdef STREAMED
    if (!level)
        last_high = t;
#endif
    switch (state) {
    case HUNT:
        if (level) {
#ifdef STREAMED
            /* due: within the slot after the frame before's trailer sample, or after an idle line */
            int32_t d = (int32_t)(t - next_rise);
            due = (have_next && (uint32_t)d - 1u < PN_COUNTS - 1) || (t - last_high) > (uint32_t)FIT_IDLE;
#endif
            origin = t;
#ifdef DUAL
            is_cmd = 0;
#endif
            word = WORD_BASE == 0;          /* slot 0: the header's 1 */
            nbits = 0;
            nedges = 0;
            grp[0] = grp[1] = (struct group){0};
            add_edge(0, -1);
            nbits = 1;
#if CHECK_CRC8
            crc = CRC_INIT;                 /* both layouts' (DUAL) */
#endif
            schedule_sample();
            state = FRAME;
        }
        break;
    case FRAME: {
        int32_t y = (int32_t)(t - origin);
        int8_t s = level ? -1 : 1;
        if (nedges == 1 && y * ((int32_t)1 << (FIT_F + 1)) < FIT_PN_F) {
            trace(EV_DISCARDED, WHY_GLITCH, word);
            state = HUNT;
            break;
        }
        add_edge(y, s);
        if (nedges == 2)
#ifdef DUAL
            c0x2 = nbits == 2 ? y >> 1 : y;
#else
            c0x2 = HEADER_LEN > 2 ? y >> 1 : y;
#endif
        schedule_sample();
        break;
    }
#ifdef HAS_ACK
    case ACK_LOW:
        if (!level)
            state = ACK_HIGH;
        break;
    case ACK_HIGH:
        if (level)
            execute(t);
        break;
#endif
    case WAIT_LOW:
        if (!level)
            state = HUNT;
        break;
    }
}

/* with interrupts off, before sleeping in a frame: compare B wakes the main loop when the next sample is due, if that
   is before the next tick (else the tick wakes it) and compare B is free or ends a pulse after it. 0: the sample is
   due within two counts, do not sleep. */
static uint8_t arm_sample_wake(void)
{
    int32_t due = (int32_t)(sample_t - now_counts());
    uint8_t c = TCNT0;
    if (due < 3)
        return 0;
    if (c + due > COUNTS_PER_MS - 3)
        return 1;
    uint8_t at = (uint8_t)(c + due);
    if (TIMSK & _BV(OCIE0B)) {
        if (!servo_pin || wake_armed || at + 3 > servo_at)
            return 1;                       /* the pulse's end comes first, or too close: it wakes the loop */
    }
    wake_armed = 1;
    OCR0B = at;
    TIMSK |= _BV(OCIE0B);                   /* a stale OCF0B wakes the loop at once: it arms again (TIFR is not
                                               written here: simavr then loses a pending interrupt) */
    return 1;
}

static void read_battery(void)
{
    ADCSRA |= _BV(ADSC);
    while (ADCSRA & _BV(ADSC))
        ;
    low_battery = ADC < BATTERY_LOW_ADC;
}

static uint8_t led_shown = LED_UNKNOWN;
static uint8_t led_held;                    /* a colour is due but could not go out yet: do not sleep */

static uint8_t led_wanted(uint16_t sms)
{
    if (state >= ACK_LOW)
        return checksum;
#ifdef DUAL
    if (cmd_moving)
        return LED_ACTION;
#endif
#ifdef STREAMED
    if (moving)
        return sp_counter;                  /* the running setpoint's counter colour (the checksum palette) */
#endif
    if (moving)
        return LED_ACTION;
#ifdef FIELD_SEQ_POS
    if (confirming)
        return LED_ACTION;
#endif
    if (sms < STATUS_ON_MS)
        return low_battery ? LED_LOW_BATTERY : LED_STATUS;
    return LED_OFF;
}

static void show_led(uint8_t want)
{
    /* 30 us with interrupts off: not just before a tick nor a servo pulse's end (it would stretch the pulse) */
    uint8_t cnt = TCNT0;
    led_held = cnt > COUNTS_PER_MS - 12 || (servo_pin && (uint8_t)(servo_at - cnt) < 10);
    if (led_held)
        return;                             /* try again at once: the hold is at most 12 counts */
    const uint8_t *c = &RGB.checksum[0][0] + 3 * want;
    uint8_t rgb[3] = {pgm_read_byte(c), pgm_read_byte(c + 1), pgm_read_byte(c + 2)};
    ws2812_send(rgb);
    led_shown = want;
}

int main(void)
{
    DDRB = _BV(PIN_LED) | _BV(PIN_SERVO_LEFT) | _BV(PIN_SERVO_RIGHT);
    PORTB = 0;
    ADMUX = _BV(REFS1) | ADC_BATTERY;       /* internal 1.1 V reference, ADC3 */
    ADCSRA = _BV(ADEN) | _BV(ADPS2) | _BV(ADPS1);   /* 125 kHz ADC clock */
    DIDR0 = _BV(ADC3D);
    read_battery();
    set_servos(0, 0);
    TCCR0A = _BV(WGM01);                    /* CTC */
    OCR0A = COUNTS_PER_MS - 1;
    TCCR0B = _BV(CS01) | _BV(CS00);         /* clk / 64 */
    TIMSK = _BV(OCIE0A);
    MCUCR = (MCUCR & ~(_BV(ISC01) | _BV(ISC00))) | _BV(ISC00);   /* INT0 on any change */
    GIFR = _BV(INTF0);
    GIMSK = _BV(INT0);
    line = (PINB >> PIN_COMPARATOR) & 1;
    set_sleep_mode(SLEEP_MODE_IDLE);        /* Timer0 keeps running */
    sei();
    for (;;) {
        cli();
        if (edge_tail == edge_head && !ticked && !led_held && (state != FRAME || arm_sample_wake())) {
            sleep_enable();
            sei();
            sleep_cpu();
            sleep_disable();
        }
        sei();
        while (edge_tail != edge_head) {
            uint8_t i = edge_tail;
            cli();
            uint32_t t = edge_t[i];
            uint8_t level = edge_level[i];
            edge_tail = (uint8_t)((i + 1) % EDGE_QUEUE);
            sei();
#ifdef PROBE
            GPIOR0 = PROBE_BEGIN;           /* tools/edge_cycles.py: the cycles an edge costs */
#endif
            on_edge(t, level);
#ifdef PROBE
            GPIOR0 = PROBE_END;
#endif
        }
        if (ticked) {
            cli();
            ticked = 0;
            uint8_t quiet = edge_tail == edge_head;
            uint32_t t = now_counts();
            uint16_t sms = status_ms;
            sei();
            if (quiet) {
#ifdef DUAL
                if (state != HUNT || moving || cmd_moving || confirming)
#elif defined(FIELD_SEQ_POS)
                if (state != HUNT || moving || confirming)
#else
                if (state != HUNT || moving)
#endif
                    advance(t);
                if (state == WAIT_LOW && !line)
                    state = HUNT;
                if (sms == 0)
                    read_battery();
            }
        }
        if (state == FRAME) {               /* a sample due: take it now, not at the next tick or edge */
            cli();
            uint8_t quiet = edge_tail == edge_head;
            uint32_t t = now_counts();
            sei();
            if (quiet && (int32_t)(t - sample_t) >= 0)
                advance(t);
        }
        uint8_t want = led_wanted(status_ms);
        if (want != led_shown)
            show_led(want);
    }
}
