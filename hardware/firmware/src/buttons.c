/* Six-button foot box firmware (A3.1): forward, backward, left, right, up, down on D22-D27 (PA0-PA5),
 * each a switch to ground with the pin's pull-up, so a pressed button reads 0.
 *
 * Timer1 ticks at 1 kHz; each tick samples the pins and debounces them: a button's state changes on the
 * BUTTONS_DEBOUNCE_MS-th sample in a row (1 ms apart) that disagrees with it. A BUTTONS frame goes out at the set rate
 * (default 200 Hz) and at once when the debounced mask changes. The steady frames matter: the station
 * takes 100 ms of silence as stale input and stops the arm (SPEC sections 5 and 9). */
#include "board.h"
#include "wire.h"

#include <avr/interrupt.h>
#include <avr/io.h>

#define BUTTONS_COUNT 6
#define BUTTONS_PIN_MASK 0x3F
#define BUTTONS_TICK_HZ 1000
#define BUTTONS_DEFAULT_RATE_HZ 200
/* Contact bounce of tactile and foot switches lasts a few ms; 5 ms of agreement filters it and keeps
 * the delay far below the 100 ms staleness limit. */
#define BUTTONS_DEBOUNCE_MS 5
#define BUTTONS_FIRMWARE "mega-buttons-1.0"

static uint8_t stable;
static uint8_t disagree[BUTTONS_COUNT];
static volatile uint16_t period_ticks;
static uint16_t ticks;
static volatile uint8_t send_due;
static volatile uint8_t due_mask;
static volatile uint32_t due_t_us;

static uint16_t rate_hz;
static uint32_t seq;

static uint16_t set_rate(uint16_t wanted)
{
    if (wanted < 1)
        wanted = 1;
    if (wanted > BUTTONS_TICK_HZ)
        wanted = BUTTONS_TICK_HZ;
    uint16_t period = (uint16_t)((BUTTONS_TICK_HZ + wanted / 2) / wanted);
    if (period < 1)
        period = 1;
    period_ticks = period;
    return (uint16_t)((BUTTONS_TICK_HZ + period / 2) / period);
}

ISR(TIMER1_COMPA_vect)
{
    uint8_t raw = (uint8_t)(~PINA) & BUTTONS_PIN_MASK; /* pressed = pulled low */
    uint8_t changed = 0;
    for (uint8_t i = 0; i < BUTTONS_COUNT; i++) {
        uint8_t bit = (uint8_t)(1 << i);
        if ((raw ^ stable) & bit) {
            if (++disagree[i] >= BUTTONS_DEBOUNCE_MS) {
                stable ^= bit;
                disagree[i] = 0;
                changed = 1;
            }
        } else {
            disagree[i] = 0;
        }
    }
    if (++ticks >= period_ticks || changed) {
        ticks = 0; /* a change restarts the steady schedule, so frames are never closer than a tick */
        due_mask = stable;
        due_t_us = board_micros();
        send_due = 1;
    }
}

static void send_info(void)
{
    uint8_t body[WIRE_INFO_BODY];
    uint8_t frame[WIRE_MAX_FRAME];
    wire_info_body(body, WIRE_KIND_BUTTONS, rate_hz, BUTTONS_COUNT, BUTTONS_FIRMWARE);
    board_send(frame, wire_frame(body, WIRE_INFO_BODY, frame));
}

static void handle_host(void)
{
    uint8_t buf[WIRE_MAX_HOST_FRAME];
    uint8_t n = board_host_frame(buf);
    uint16_t wanted = 0;
    switch (wire_parse_host(buf, n, &wanted)) {
    case WIRE_SET_RATE:
        cli();
        rate_hz = set_rate(wanted);
        sei();
        send_info();
        break;
    case WIRE_REQUEST_INFO:
        send_info();
        break;
    default:
        break;
    }
}

int main(void)
{
    board_init();
    DDRA &= (uint8_t)~BUTTONS_PIN_MASK;
    PORTA |= BUTTONS_PIN_MASK; /* pull-ups: a released button reads 1 */
    rate_hz = set_rate(BUTTONS_DEFAULT_RATE_HZ);
    /* Timer1 CTC at 1 kHz: 16 MHz / 64 / 250. */
    TCCR1A = 0;
    TCCR1B = (1 << WGM12);
    OCR1A = (uint16_t)(F_CPU / 64UL / BUTTONS_TICK_HZ - 1);
    TIMSK1 = (1 << OCIE1A);
    TCCR1B = (1 << WGM12) | (1 << CS11) | (1 << CS10);
    sei();
    send_info();
    for (;;) {
        board_sleep_unless(&send_due);
        if (board_host_pending)
            handle_host();
        if (!send_due)
            continue;
        cli();
        uint8_t mask = due_mask;
        uint32_t t_us = due_t_us;
        send_due = 0;
        sei();
        uint8_t body[WIRE_BUTTONS_BODY];
        uint8_t frame[WIRE_MAX_FRAME];
        wire_buttons_body(body, seq, t_us, mask);
        seq++;
        board_send(frame, wire_frame(body, WIRE_BUTTONS_BODY, frame));
    }
}
