/* The simavr shim: one simulated ATtiny85 running the robot firmware (an ELF), for the arena via ctypes.

   Per robot: its own clock (the core's frequency is the robot's, 8 MHz off by its clock error), PB2 driven
   from the arena's comparator output at given cycles, and what the firmware does, as records stamped with
   the core's cycle: each WS2812 frame decoded from PB1 (GRB bits timed by their high time), each servo pulse
   on PB0 / PB4 (its width in cycles), each trace write to GPIOR0 (the firmware's decisions). The core sleeps
   between its 1 ms ticks: simavr's sleep callback is a no-op here, so a sleeping robot costs nothing. */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include <simavr/avr_adc.h>
#include <simavr/avr_extint.h>
#include <simavr/avr_ioport.h>
#include <simavr/sim_avr.h>
#include <simavr/sim_cycle_timers.h>
#include <simavr/sim_elf.h>
#include <simavr/sim_irq.h>

enum { REC_LED = 1, REC_SERVO = 2, REC_TRACE = 3 };
enum { PIN_SERVO_LEFT = 0, PIN_LED = 1, PIN_COMPARATOR = 2, PIN_SERVO_RIGHT = 4 };
#define GPIOR0_ADDR 0x31                 /* data addresses of GPIOR0..2 on the ATtiny85 */
#define GPIOR1_ADDR 0x32
#define GPIOR2_ADDR 0x33
#define WS2812_RESET_CYCLES 400          /* 50 us low at 8 MHz: a new frame */
#define WS2812_ONE_CYCLES 5              /* high for 5 cycles or more: a 1 (the firmware: 3 or 6) */

typedef struct {
    uint64_t cycle;
    uint32_t value;                      /* LED: 0xRRGGBB; servo: width in cycles; trace: frame word */
    uint8_t kind;
    uint8_t a;                           /* servo: 0 left, 1 right; trace: GPIOR0 */
    uint16_t pad;
} shim_rec_t;

typedef struct {
    avr_t *avr;
    avr_irq_t *comparator;
    shim_rec_t *recs;
    int n, cap;
    int level[8];
    uint64_t rise[8];
    uint64_t led_fall;
    uint32_t led_bits;
    int led_n;
    uint64_t steps;                      /* avr_run calls: instructions and sleeps */
    int crashed;
} shim_t;

static void push(shim_t *s, uint8_t kind, uint8_t a, uint32_t value)
{
    if (s->n == s->cap) {
        int cap = s->cap ? 2 * s->cap : 256;
        shim_rec_t *r = realloc(s->recs, cap * sizeof *r);
        if (!r)
            return;
        s->recs = r;
        s->cap = cap;
    }
    shim_rec_t *r = &s->recs[s->n++];
    r->cycle = s->avr->cycle;
    r->kind = kind;
    r->a = a;
    r->value = value;
    r->pad = 0;
}

static void on_pin(struct avr_irq_t *irq, uint32_t value, void *param)
{
    shim_t *s = param;
    int pin = irq->irq, v = value & 1;
    if (v == s->level[pin])
        return;
    s->level[pin] = v;
    uint64_t now = s->avr->cycle;
    if (v) {
        if (pin == PIN_LED && now - s->led_fall > WS2812_RESET_CYCLES)
            s->led_n = 0, s->led_bits = 0;
        s->rise[pin] = now;
        return;
    }
    uint64_t width = now - s->rise[pin];
    if (pin == PIN_LED) {
        s->led_fall = now;
        s->led_bits = (s->led_bits << 1) | (width >= WS2812_ONE_CYCLES);
        if (++s->led_n == 24) {          /* GRB -> RGB */
            uint32_t g = s->led_bits >> 16 & 0xff, r = s->led_bits >> 8 & 0xff, b = s->led_bits & 0xff;
            push(s, REC_LED, 0, r << 16 | g << 8 | b);
            s->led_n = 0, s->led_bits = 0;
        }
    } else {
        push(s, REC_SERVO, pin == PIN_SERVO_RIGHT, (uint32_t)width);
    }
}

static void on_trace(struct avr_t *avr, avr_io_addr_t addr, uint8_t v, void *param)
{
    shim_t *s = param;
    avr->data[addr] = v;
    push(s, REC_TRACE, v, avr->data[GPIOR1_ADDR] | (uint32_t)avr->data[GPIOR2_ADDR] << 8);
}

static void no_sleep(avr_t *avr, avr_cycle_count_t how_long)
{
    (void)avr;
    (void)how_long;
}

static void quiet_logger(avr_t *avr, const int level, const char *format, va_list ap)
{
    (void)avr;
    (void)level;
    (void)format;
    (void)ap;
}

static avr_cycle_count_t wake(avr_t *avr, avr_cycle_count_t when, void *param)
{
    (void)avr;
    (void)when;
    (void)param;
    return 0;
}

shim_t *shim_new(const char *elf, uint32_t frequency, uint32_t adc3_mv)
{
    elf_firmware_t f;
    memset(&f, 0, sizeof f);
    avr_global_logger_set(quiet_logger);
    if (elf_read_firmware(elf, &f) != 0)
        return NULL;
    avr_t *avr = avr_make_mcu_by_name("attiny85");
    if (!avr)
        return NULL;
    avr_init(avr);
    avr->log = 0;
    avr_load_firmware(avr, &f);
    avr->frequency = frequency;
    avr->sleep = no_sleep;
    shim_t *s = calloc(1, sizeof *s);
    s->avr = avr;
    s->comparator = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), PIN_COMPARATOR);
    int pins[] = {PIN_SERVO_LEFT, PIN_LED, PIN_SERVO_RIGHT};
    for (int i = 0; i < 3; i++)
        avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), pins[i]), on_pin, s);
    avr_register_io_write(avr, GPIOR0_ADDR, on_trace, s);
    avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC3), adc3_mv);
    /* PB2 starts low without raising it: a low raised before the firmware has set INT0 to any change would
       start simavr's low-level polling (every cycle, until the pin goes high); and no level polling at all */
    avr_extint_set_strict_lvl_trig(avr, 0, 0);
    return s;
}

/* the battery sense pin (ADC3) now reads mv millivolts: the next conversion the firmware starts sees it */
void shim_set_adc3(shim_t *s, uint32_t mv)
{
    avr_raise_irq(avr_io_getirq(s->avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC3), mv);
}

static void run_to(shim_t *s, uint64_t cycle)
{
    avr_t *avr = s->avr;
    if (avr->cycle >= cycle)
        return;
    avr_cycle_timer_register(avr, cycle - avr->cycle, wake, s);   /* a sleeping core wakes here */
    while (avr->cycle < cycle) {
        /* a SLEEP executed within two cycles of the end would meet this timer as it falls asleep: simavr fires it
           and then skips the sleep on to the next timer event (a comparator change injected there, 2,500 cycles
           late: a misread frame); stop short instead, the change comes a cycle or two early */
        if (cycle - avr->cycle <= 2 && (avr->flash[avr->pc] | avr->flash[avr->pc + 1] << 8) == 0x9588)
            break;
        int st = avr_run(avr);
        s->steps++;
        if (st == cpu_Done || st == cpu_Crashed) {
            s->crashed = 1;
            break;
        }
    }
    avr_cycle_timer_cancel(avr, wake, s);
}

/* set PB2 to levels[i] at cycles[i] (ascending), then run to end; -1 if the core stopped */
int shim_run(shim_t *s, int n, const uint64_t *cycles, const uint8_t *levels, uint64_t end)
{
    for (int i = 0; i < n && !s->crashed; i++) {
        run_to(s, cycles[i]);
        avr_raise_irq(s->comparator, levels[i] ? 1 : 0);
    }
    if (!s->crashed)
        run_to(s, end);
    return s->crashed ? -1 : 0;
}

/* move up to max records into out; returns how many */
int shim_take(shim_t *s, shim_rec_t *out, int max)
{
    int k = s->n < max ? s->n : max;
    memcpy(out, s->recs, k * sizeof *out);
    memmove(s->recs, s->recs + k, (s->n - k) * sizeof *out);
    s->n -= k;
    return k;
}

uint64_t shim_cycle(shim_t *s) { return s->avr->cycle; }
uint64_t shim_steps(shim_t *s) { return s->steps; }
int shim_record_size(void) { return (int)sizeof(shim_rec_t); }

void shim_free(shim_t *s)
{
    if (!s)
        return;
    avr_terminate(s->avr);
    free(s->avr);
    free(s->recs);
    free(s);
}
