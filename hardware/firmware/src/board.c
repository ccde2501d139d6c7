/* Shared board support for the pedal and the button box; see board.h for why each piece exists. */
#include "board.h"
#include "wire.h"

#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>

/* 256 bytes with 8-bit indices wrap by themselves; it holds 8 SAMPLE frames (29 bytes each), i.e. 8 ms
 * of stream at 1 kHz, which covers any burst (INFO next to a SAMPLE) at the line's 50 kB/s. */
static uint8_t tx_ring[256];
static volatile uint8_t tx_head; /* written by the main loop only */
static volatile uint8_t tx_tail; /* written by the UDRE interrupt only */

static uint8_t rx_buf[WIRE_MAX_HOST_FRAME];
static uint8_t rx_len;
static uint8_t rx_overlong;
static uint8_t rx_frame[WIRE_MAX_HOST_FRAME];
static volatile uint8_t rx_frame_len;
volatile uint8_t board_host_pending;
volatile uint16_t board_frames_dropped;

static volatile uint32_t t3_overflows;

void board_init(void)
{
    /* UART0 (the USB-serial bridge of the Mega): 500 000 baud 8N1 with U2X. */
    /* U2X before the divisor, and the divisor's high byte before its low byte: writing UBRR0L is
     * what latches the new rate (in the silicon, and in simavr, which reads U2X at that moment). */
    UCSR0A = (1 << U2X0);
    UBRR0H = (uint8_t)(BOARD_UBRR >> 8);
    UBRR0L = (uint8_t)BOARD_UBRR;
    UCSR0C = (1 << UCSZ01) | (1 << UCSZ00);
    UCSR0B = (1 << RXEN0) | (1 << TXEN0) | (1 << RXCIE0);
    /* Timer3 free-running at 16 MHz / 8 = 2 MHz: micros = ticks / 2, overflow every 32.768 ms. */
    TCCR3A = 0;
    TCCR3B = (1 << CS31);
    TIMSK3 = (1 << TOIE3);
    set_sleep_mode(SLEEP_MODE_IDLE);
}

ISR(TIMER3_OVF_vect)
{
    t3_overflows++;
}

uint32_t board_micros(void)
{
    uint8_t sreg = SREG;
    cli();
    uint16_t ticks = TCNT3;
    uint32_t ovf = t3_overflows;
    /* An overflow that happened since interrupts were masked is still pending in TOV3. */
    if ((TIFR3 & (1 << TOV3)) && ticks < 0x8000)
        ovf++;
    SREG = sreg;
    return (ovf << 15) + (ticks >> 1);
}

uint8_t board_send(const uint8_t *frame, uint8_t len)
{
    uint8_t head = tx_head;
    uint8_t room = (uint8_t)(tx_tail - head - 1);
    if (len > room) {
        board_frames_dropped++;
        return 0;
    }
    for (uint8_t i = 0; i < len; i++)
        tx_ring[(uint8_t)(head + i)] = frame[i];
    tx_head = (uint8_t)(head + len);
    UCSR0B |= (1 << UDRIE0);
    return 1;
}

ISR(USART0_UDRE_vect)
{
    uint8_t tail = tx_tail;
    if (tail == tx_head) {
        UCSR0B &= (uint8_t)~(1 << UDRIE0);
        return;
    }
    UDR0 = tx_ring[tail];
    tx_tail = (uint8_t)(tail + 1);
}

ISR(USART0_RX_vect)
{
    uint8_t status = UCSR0A;
    uint8_t b = UDR0;
    if (status & ((1 << FE0) | (1 << DOR0))) {
        rx_overlong = 1; /* a damaged byte spoils the frame: drop it up to the next 0x00 */
        return;
    }
    if (b != 0) {
        if (rx_len < sizeof rx_buf)
            rx_buf[rx_len++] = b;
        else
            rx_overlong = 1;
        return;
    }
    /* 0x00 ends a frame: hand it to the main loop unless it is junk or the last one is unread. */
    if (!rx_overlong && rx_len > 0 && !board_host_pending) {
        for (uint8_t i = 0; i < rx_len; i++)
            rx_frame[i] = rx_buf[i];
        rx_frame_len = rx_len;
        board_host_pending = 1;
    }
    rx_len = 0;
    rx_overlong = 0;
}

uint8_t board_host_frame(uint8_t *out)
{
    if (!board_host_pending)
        return 0;
    uint8_t n = rx_frame_len;
    for (uint8_t i = 0; i < n; i++)
        out[i] = rx_frame[i];
    board_host_pending = 0;
    return n;
}

void board_sleep_unless(volatile uint8_t *flag)
{
    cli();
    if (*flag || board_host_pending) {
        sei();
        return;
    }
    sleep_enable();
    sei(); /* sei lets exactly one more instruction run first, so no wake-up is lost before sleep */
    sleep_cpu();
    sleep_disable();
}
