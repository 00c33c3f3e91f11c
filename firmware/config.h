/* The robot's hardware: an Adafruit Trinket 3.3 V (ATtiny85, 8 MHz internal RC clock). firmware/README.md has
   the contract; the link's constants are generated (build/link_gen.h), never set here. */
#ifndef CONFIG_H
#define CONFIG_H

#ifndef F_CPU
#define F_CPU 8000000UL
#endif

/* pins (port B) */
#define PIN_COMPARATOR PB2     /* INT0: the comparator's output, high = the spot on the panel is bright */
#define PIN_LED PB1            /* WS2812b data (GRB, 800 kHz) */
#define PIN_SERVO_LEFT PB0     /* continuous-rotation servos, 50 Hz */
#define PIN_SERVO_RIGHT PB4
#define ADC_BATTERY 3          /* PB3 = ADC3: the battery through a divider */

/* servos: 1500 us stops; left 1500 + 70 x speed, right 1500 - 70 x speed (mirrored mounting) */
#define SERVO_STOP_US 1500
#define SERVO_US_PER_SPEED 70
#define SERVO_PERIOD_MS 20
/* a pulse ends this long after its count (compare B comes 3 counts early and waits for it): negative, the pulse
   begins in the tick interrupt later after its tick than it ends after its count */
#define SERVO_LATENCY_US (-4)
/* a pulse ended in the tick interrupt itself (its end under 32 us into the ms) ends this much later than its spin */
#define SERVO_TICK_LATENCY_US (-2)

/* battery: a 3.7 V LiPo (4.2 V full) through 39k over 10k, read against the internal 1.1 V reference;
   the status colour is red below BATTERY_LOW_MV (generated: [arena] battery_low_v) */
#define BATTERY_R_TOP 39
#define BATTERY_R_BOTTOM 10
#define ADC_REF_MV 1100UL
#define BATTERY_LOW_ADC (BATTERY_LOW_MV * BATTERY_R_BOTTOM * 1024UL / ((BATTERY_R_TOP + BATTERY_R_BOTTOM) * ADC_REF_MV))

/* Timer0: prescaler 64, so one count is 8 us of the robot's clock; CTC at 125 counts = the 1 ms tick */
#define US_PER_COUNT 8
#define COUNTS_PER_MS 125
#define MS_COUNTS(ms) ((ms) * (uint32_t)COUNTS_PER_MS)   /* the tables of durations and holds: no multiply at run time */

#endif
