/* What both sketches share on the Arduino Mega 2560 (ATmega2560, 16 MHz): the UART at 500 000 baud
 * with an interrupt-driven transmit ring, host frames collected by the receive interrupt, and a
 * micros() clock for t_us. Each device's main loop sleeps until an interrupt has work for it. */
#ifndef FW_BOARD_H
#define FW_BOARD_H

#include <stdint.h>

#ifndef F_CPU
#define F_CPU 16000000UL
#endif
#define BOARD_BAUD 500000UL
/* U2X: the UART divides by 8, so UBRR = 16 MHz / (8 x 500 000) - 1 = 3 exactly (0 % error). */
#define BOARD_UBRR (F_CPU / (8UL * BOARD_BAUD) - 1UL)

void board_init(void);
/* Microseconds since boot; wraps after 2^32 us like Arduino's micros(). Safe in and out of ISRs. */
uint32_t board_micros(void);
/* Queue a whole frame for the UART, or nothing: 1 if queued, 0 if the ring had no room for all of it
 * (the caller has still spent the seq, so the host sees the gap). */
uint8_t board_send(const uint8_t *frame, uint8_t len);
/* The host frame the receive interrupt completed (COBS bytes without the 0x00), or 0 if none. */
uint8_t board_host_frame(uint8_t *out);
/* Sleep (idle mode: timers, ADC and UART keep running) unless *flag is already set. */
void board_sleep_unless(volatile uint8_t *flag);

extern volatile uint8_t board_host_pending;
extern volatile uint16_t board_frames_dropped;

#endif
