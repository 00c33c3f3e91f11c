/* SwarmBot robot firmware: the receiver of docs/protocol.md on an ATtiny85 (Adafruit Trinket, 8 MHz RC clock).

   The comparator's output on PB2 raises INT0 on every change; the interrupt stamps the edge with the robot's
   own clock (Timer0, 8 us a count) into a small queue. The main loop takes edges in order and runs the same
   receiver as the Python model (services/arena/firmware.py): hunt for the header 1; fit the eye centre C, the
   bit period P and the front end's edge asymmetry a to the frame's edges (weighted least squares with priors);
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

/* ------------------------------------------------------------------ the trace (GPIOR2:GPIOR1 = frame word) */
enum { EV_DECODED = 1, EV_EXECUTED = 2, EV_DISCARDED = 3, EV_FINISHED = 4, EV_REPEAT = 5, EV_SETPOINT = 6 };
enum { WHY_GLITCH = 0, WHY_HEADER_SLOT = 1, WHY_BAD_HEADER = 2, WHY_PARITY = 3, WHY_NO_ACK = 4, WHY_NO_DATA = 5,
       WHY_CRC = 6, WHY_TRAILER = 7, WHY_UNSYNC = 8, WHY_DONE = 0, WHY_REPLACED = 1 };

typedef uint16_t frame_t;
#ifdef PROBE
enum { PROBE_BEGIN = 0xf8, PROBE_END = 0xf0 };   /* trace kind 0: no event; only a -DPROBE build writes them */
#endif

static void trace(uint8_t kind, uint8_t why, frame_t word)
{
    GPIOR1 = (uint8_t)word;
    GPIOR2 = (uint8_t)(word >> 8);
    GPIOR0 = (uint8_t)(kind | (why << 3));
}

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
static volatile uint8_t servo_ms, servo_restart, servo_pin, servo_spin;

static inline void spin_us(uint8_t us)
{
    if (us)
        _delay_loop_2((uint16_t)us * (F_CPU / 4000000UL));   /* 4 cycles an iteration */
}

ISR(TIMER0_COMPB_vect)
{
    spin_us(servo_spin);
    PORTB &= ~servo_pin;
    TIMSK &= ~_BV(OCIE0B);
}

ISR(TIMER0_COMPA_vect)
{
    uint8_t s = servo_ms;
    if (s < 4) {
        uint8_t k = s >> 1, pin = k ? _BV(PIN_SERVO_RIGHT) : _BV(PIN_SERVO_LEFT);
        if (!(s & 1)) {
            PORTB |= pin;                   /* the pulse begins */
        } else {                            /* and ends in this ms */
            uint8_t cnt = servo_cnt[k];
            if (cnt < 4) {                  /* too near the tick for compare B: end it here */
                spin_us((uint8_t)(cnt * US_PER_COUNT + servo_rem[k]));
                PORTB &= ~pin;
            } else {
                servo_pin = pin;
                servo_spin = servo_rem[k];
                OCR0B = cnt;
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

static const uint8_t RGB_CHECKSUM[4][3] PROGMEM = CHECKSUM_RGB;
static const uint8_t RGB_IDLE[3] PROGMEM = STATUS_RGB_IDLE;
static const uint8_t RGB_LOW_BATTERY[3] PROGMEM = STATUS_RGB_LOW_BATTERY;
static const uint8_t RGB_ACTION[3] PROGMEM = STATUS_RGB_DOING_ACTION;
static const uint8_t RGB_OFF[3] PROGMEM = {0, 0, 0};

/* ------------------------------------------------------------------ the receiver */
enum { HUNT, FRAME, WAIT_LOW, ACK_LOW, ACK_HIGH };

#define PN ((float)(BIT_US / US_PER_COUNT))                       /* nominal bit period, counts */
#define SIGMA_EDGE (FIT_SIGMA_EDGE_POLLS * (float)(POLL_US / US_PER_COUNT))
#define RP ((SIGMA_EDGE / (FIT_SIGMA_PERIOD * PN)) * (SIGMA_EDGE / (FIT_SIGMA_PERIOD * PN)))
#define RA ((SIGMA_EDGE / (FIT_SIGMA_ASYM_BITS * PN)) * (SIGMA_EDGE / (FIT_SIGMA_ASYM_BITS * PN)))
#define P_LO (PN * (1.0f - 3 * FIT_SIGMA_PERIOD))
#define P_HI (PN * (1.0f + 3 * FIT_SIGMA_PERIOD))
#define ACK_SPAN ((FRAME_SLOTS - 0.5f + ACK_TIMEOUT_BITS) * PN)   /* header centre -> end of the ACK wait */

static uint8_t state = HUNT;
static uint8_t line;                        /* the comparator's level after the last edge taken */
static uint32_t origin;                     /* the header's rising edge: frame times count from it */
static frame_t word;                        /* the slots sampled so far, slot k = bit k - WORD_BASE */
#if CHECK_CRC8
static uint8_t crc;                         /* the CRC register over the covered and check slots so far */
#endif
static uint8_t nbits, nedges;
/* the fit's sums over the edges (time y in counts, boundary index j, s = +1 fall / -1 rise), with h = 2j - 1:
   all integers, so adding an edge costs no float arithmetic */
static int16_t sh, shh, ss, shs;
static int32_t sy, shy, ssy;
static float fc, fp, fa;                    /* the fit: eye centre of slot 0, bit period, asymmetry */
static float c0;                            /* centre of the header 1 */
static int32_t sample_at, deadline;         /* counts after origin */
static uint8_t checksum;
#ifdef STREAMED
static float pprior = PN;                   /* the bit period's prior: the last checked frame's period */
static uint8_t due;                         /* the frame being received began where a frame was due */
static uint8_t have_next;
static uint32_t next_rise;                  /* the last frame's trailer sample: the next due header rises within a
                                               slot after it */
/* when the line last went low (the end of the last 1); at reset as if long ago: the first frame is due */
static uint32_t last_high = (uint32_t)-(int32_t)(IDLE_SLOTS * PN + 1);
static uint8_t sp_counter;                  /* the running setpoint's counter: its colour */
static uint16_t sp_data = 0xffff;           /* the running setpoint's data slots, as meant (a repeat: the same) */
#else
#define pprior PN
#endif

static uint8_t moving;
static uint32_t motion_end;                 /* the yellow confirmation and the motion end here */
static uint8_t low_battery;
#ifdef FIELD_SEQ_POS
static uint8_t last_seq = 0xff;             /* the seq of the last command executed; none after reset */
static uint8_t confirming;                  /* a repeat's yellow, until its ACK wait would have ended */
static uint32_t confirm_end;
#endif

/* solve the normal equations (symmetric positive definite: Gauss-Jordan without pivoting, as a loop: small) */
static void fit(void)
{
    float m[3][4] = {
        {nedges, 0.5f * sh, ss, sy},
        {0.5f * sh, 0.25f * shh + RP, 0.5f * shs, 0.5f * shy + RP * pprior},
        {ss, 0.5f * shs, nedges + RA, ssy},
    };
    for (uint8_t c = 0; c < 3; c++)
        for (uint8_t r = 0; r < 3; r++)
            if (r != c) {
                float f = m[r][c] / m[c][c];
                for (uint8_t k = c; k < 4; k++)
                    m[r][k] -= f * m[c][k];
            }
    fc = m[0][3] / m[0][0];
    fp = m[1][3] / m[1][1];
    fa = m[2][3] / m[2][2];
    if (fp < P_LO)
        fp = P_LO;
    if (fp > P_HI)
        fp = P_HI;
}

static void add_edge(int32_t y, int8_t s, int8_t j)
{
    int8_t h = (int8_t)(2 * j - 1);
    nedges++;
    sh += h;
    shh += h * h;
    ss += s;
    shs += h * s;
    sy += y;
    shy += h * y;
    ssy += s > 0 ? y : -y;
    fit();
}

static void schedule_sample(void)
{
    sample_at = (int32_t)(fc + nbits * fp);
}

static inline uint8_t parity16(frame_t x)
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
    if (line != TRAILER_BIT)                /* the trailer is the last slot: the one just sampled */
        return discard(WHY_TRAILER);
#endif
    if (!(word & DATA_MASK))            /* never sent: a light held on, or a lone flash, through the front end */
        return discard(WHY_NO_DATA);
    return 1;
}

static void end_frame(uint32_t t)
{
#ifdef STREAMED
    /* the next frame is due where this one's trailer ends, if this one was due or checks */
    uint8_t ok = frame_ok();
    next_rise = origin + (uint32_t)sample_at;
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
#else
    (void)t;
    if (!frame_ok())
        return;
    checksum = parity16(word & CHECKSUM_MASK0) | (uint8_t)(parity16(word & CHECKSUM_MASK1) << 1);
    if (nedges < 2)
        c0 = fc;
    deadline = (int32_t)(c0 + ACK_SPAN);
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
    if ((uint8_t)(k - COVERED_POS) < COVERED_LEN + 8) {
        uint8_t fb = (uint8_t)((crc >> 7) ^ line);
        crc = (uint8_t)(crc << 1);
        if (fb)
            crc ^= CRC_POLY;
    }
#endif
    nbits++;
    if (nbits == 2 && line != ((HEADER_BITS >> 1) & 1)) {
        trace(EV_DISCARDED, WHY_HEADER_SLOT, word);
#ifdef STREAMED
        have_next = 0;                      /* the next frame is not due: it locks the robot on again */
#endif
        state = WAIT_LOW;
        return;
    }
    if (nbits == FRAME_SLOTS) {
        end_frame(t);
        return;
    }
    schedule_sample();
}

#ifndef STREAMED
static const int8_t LEFT[] PROGMEM = LEFT_TABLE;
static const int8_t RIGHT[] PROGMEM = RIGHT_TABLE;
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

#ifdef STREAMED
static const uint16_t HOLDS[] PROGMEM = HOLDS_MS;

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
    if (moving && !repeat)
        trace(EV_FINISHED, WHY_REPLACED, 0);
    if (!repeat)
        set_servos_us(level_us((w >> (LEFT_POS - WORD_BASE)) & ((1u << LEFT_WIDTH) - 1)),
                      level_us((w >> (RIGHT_POS - WORD_BASE)) & ((1u << RIGHT_WIDTH) - 1)));
    sp_data = data;
    sp_counter = (uint8_t)((w >> (FIELD_COUNTER_POS - WORD_BASE)) & ((1u << FIELD_COUNTER_WIDTH) - 1));
    moving = 1;
    motion_end = t + (uint32_t)pgm_read_word(&HOLDS[(w >> (FIELD_HOLD_POS - WORD_BASE)) &
                                                    ((1u << FIELD_HOLD_WIDTH) - 1)]) * COUNTS_PER_MS;
    trace(EV_SETPOINT, repeat, word);
}
#else
static const uint16_t DURATIONS[] PROGMEM = DURATIONS_MS;

static void execute(uint32_t t)
{
    uint16_t ms = pgm_read_word(&DURATIONS[field(FIELD_DURATION_POS, FIELD_DURATION_WIDTH)]);
#ifdef FIELD_SEQ_POS
    uint8_t seq = field(FIELD_SEQ_POS, FIELD_SEQ_WIDTH);
    if (seq == last_seq) {                  /* a repeat of the command executed last: confirm, do not drive */
        trace(EV_REPEAT, 0, word);
        confirming = 1;
        confirm_end = origin + (uint32_t)deadline;
        state = WAIT_LOW;
        return;
    }
    last_seq = seq;
#endif
    if (moving)
        trace(EV_FINISHED, WHY_REPLACED, 0);
    set_servos((int8_t)pgm_read_byte(&LEFT[field(LEFT_POS, LEFT_WIDTH)]),
               (int8_t)pgm_read_byte(&RIGHT[field(RIGHT_POS, RIGHT_WIDTH)]));
    moving = 1;
    motion_end = t + (uint32_t)ms * COUNTS_PER_MS;
    trace(EV_EXECUTED, 0, word);
    state = WAIT_LOW;
}
#endif

/* everything due by time t (samples, the ACK deadline, the motion's end), with the line as it was */
static void advance(uint32_t t)
{
    if (moving && (int32_t)(t - motion_end) >= 0) {
        set_servos(0, 0);
        trace(EV_FINISHED, WHY_DONE, 0);
        moving = 0;
#ifdef STREAMED
        sp_data = 0xffff;
#endif
    }
#ifdef FIELD_SEQ_POS
    if (confirming && (int32_t)(t - confirm_end) >= 0)
        confirming = 0;
#endif
    int32_t rel = (int32_t)(t - origin);
    while (state == FRAME && rel >= sample_at)
        take_sample(t);
    if ((state == ACK_LOW || state == ACK_HIGH) && rel >= deadline) {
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
            due = (have_next && d > 0 && d < (int32_t)PN) || (t - last_high) > (uint32_t)(IDLE_SLOTS * PN);
#endif
            origin = t;
            word = WORD_BASE == 0;          /* slot 0: the header's 1 */
            nbits = 1;
#if CHECK_CRC8
            crc = CRC_INIT;
#endif
            nedges = 0;
            sh = shh = ss = shs = 0;
            sy = shy = ssy = 0;
            add_edge(0, -1, 0);
            schedule_sample();
            state = FRAME;
        }
        break;
    case FRAME: {
        int32_t y = (int32_t)(t - origin);
        int8_t s = level ? -1 : 1;
        float x = ((float)y - (s > 0 ? fa : -fa) - fc) / fp + 0.5f;
        int8_t j = (int8_t)(x >= 0 ? (int16_t)(x + 0.5f) : -(int16_t)(0.5f - x));
        if (nedges == 1 && y < 0.5f * PN) {
            trace(EV_DISCARDED, WHY_GLITCH, word);
            state = HUNT;
            break;
        }
        add_edge(y, s, j);
        if (nedges == 2)
            c0 = 0.5f * (float)y;
        schedule_sample();
        break;
    }
#ifndef STREAMED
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

static void read_battery(void)
{
    ADCSRA |= _BV(ADSC);
    while (ADCSRA & _BV(ADSC))
        ;
    low_battery = ADC < BATTERY_LOW_ADC;
}

/* what the LED should show: a checksum colour 0..3, or one of these */
enum { LED_ACTION = 4, LED_STATUS, LED_LOW_BATTERY, LED_OFF, LED_UNKNOWN };
static uint8_t led_shown = LED_UNKNOWN;

static uint8_t led_wanted(uint16_t sms)
{
    if (state == ACK_LOW || state == ACK_HIGH)
        return checksum;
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
    /* 30 us with interrupts off: not while a servo pulse is high nor just before a tick */
    if ((PORTB & (_BV(PIN_SERVO_LEFT) | _BV(PIN_SERVO_RIGHT))) || TCNT0 > COUNTS_PER_MS - 12)
        return;                             /* try again at the next wake */
    const uint8_t *c = want < 4 ? RGB_CHECKSUM[want] : want == LED_ACTION ? RGB_ACTION
                     : want == LED_STATUS ? RGB_IDLE : want == LED_LOW_BATTERY ? RGB_LOW_BATTERY : RGB_OFF;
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
        if (edge_tail == edge_head && !ticked) {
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
#ifdef FIELD_SEQ_POS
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
        uint8_t want = led_wanted(status_ms);
        if (want != led_shown)
            show_led(want);
    }
}
