/* Pedal firmware (report Ch. 3): the eight load-cell amplifiers on A0-A7 scanned at the set rate,
 * each scan sent as one SAMPLE frame (SPEC section 5).
 *
 * Timer1 in CTC mode starts a scan at the rate; the ADC interrupt stores each channel and starts the
 * next, so nothing busy-waits and the scan time never depends on the main loop. The main loop only
 * encodes finished scans and answers the host.
 *
 * Fastest scan (derived, not measured): ADC clock = 16 MHz / 128 = 125 kHz, the slowest prescaler that
 * keeps it inside the 50-200 kHz the datasheet asks for 10-bit accuracy. A conversion takes 13 ADC
 * clocks, and starting the next one from the interrupt waits up to one more, so eight channels take at
 * most 8 x 14 / 125 kHz = 896 us: 1116 scans/s. PEDAL_MAX_RATE_HZ keeps 1100 to leave the interrupt
 * entry and the mux change some room. */
#include "board.h"
#include "wire.h"

#include <avr/interrupt.h>
#include <avr/io.h>

#define PEDAL_CHANNELS 8
#define PEDAL_DEFAULT_RATE_HZ 1000
#define PEDAL_MAX_RATE_HZ 1100
#define PEDAL_FIRMWARE "mega-pedal-1.0"

static volatile uint8_t channel;
static volatile uint8_t scanning;
static volatile uint32_t scan_t_us;
static uint16_t work[PEDAL_CHANNELS];
static volatile uint16_t ready[PEDAL_CHANNELS];
static volatile uint32_t ready_t_us;
static volatile uint8_t scan_ready;
/* A tick that came while the previous scan still ran: only possible above PEDAL_MAX_RATE_HZ. */
static volatile uint16_t scan_overruns;

static uint16_t rate_hz;
static uint32_t seq;

/* Program Timer1 for the nearest rate it can make; returns the rate actually used, which INFO reports. */
static uint16_t set_rate(uint16_t wanted)
{
    if (wanted < 1)
        wanted = 1;
    if (wanted > PEDAL_MAX_RATE_HZ)
        wanted = PEDAL_MAX_RATE_HZ;
    /* The smallest prescaler whose 16-bit compare value still reaches down to the wanted rate. */
    static const uint16_t prescalers[] = {8, 64, 256, 1024};
    static const uint8_t cs_bits[] = {(1 << CS11), (1 << CS11) | (1 << CS10), (1 << CS12),
                                      (1 << CS12) | (1 << CS10)};
    uint8_t k = 0;
    uint32_t tick_hz = F_CPU / prescalers[0];
    while (k < 3 && tick_hz / wanted > 65536UL) {
        k++;
        tick_hz = F_CPU / prescalers[k];
    }
    uint32_t top = (tick_hz + wanted / 2) / wanted; /* ticks per scan, rounded */
    if (top > 65536UL)
        top = 65536UL;
    uint8_t sreg = SREG;
    cli();
    TCCR1B = (1 << WGM12); /* CTC first, clock stopped, so the new compare value applies cleanly */
    TCCR1A = 0;
    TCNT1 = 0;
    OCR1A = (uint16_t)(top - 1);
    TIFR1 = (1 << OCF1A);
    TIMSK1 = (1 << OCIE1A);
    TCCR1B = (1 << WGM12) | cs_bits[k]; /* CTC on OCR1A */
    SREG = sreg;
    return (uint16_t)((tick_hz + top / 2) / top);
}

static void start_channel(uint8_t ch)
{
    /* AVcc reference (the amplifiers run from the Mega's 5 V); MUX5 = 0 selects ADC0-ADC7 = A0-A7. */
    ADMUX = (1 << REFS0) | ch;
    ADCSRA |= (1 << ADSC);
}

ISR(TIMER1_COMPA_vect)
{
    if (scanning) {
        scan_overruns++;
        return;
    }
    scanning = 1;
    scan_t_us = board_micros();
    channel = 0;
    start_channel(0);
}

ISR(ADC_vect)
{
    uint8_t ch = channel;
    work[ch] = ADC;
    ch++;
    if (ch < PEDAL_CHANNELS) {
        channel = ch;
        start_channel(ch);
        return;
    }
    for (uint8_t i = 0; i < PEDAL_CHANNELS; i++)
        ready[i] = work[i];
    ready_t_us = scan_t_us;
    scan_ready = 1; /* an unsent scan is replaced: the main loop encodes in well under a scan time */
    scanning = 0;
}

static void send_info(void)
{
    uint8_t body[WIRE_INFO_BODY];
    uint8_t frame[WIRE_MAX_FRAME];
    wire_info_body(body, WIRE_KIND_PEDAL, rate_hz, PEDAL_CHANNELS, PEDAL_FIRMWARE);
    board_send(frame, wire_frame(body, WIRE_INFO_BODY, frame));
}

static void handle_host(void)
{
    uint8_t buf[WIRE_MAX_HOST_FRAME];
    uint8_t n = board_host_frame(buf);
    uint16_t wanted = 0;
    switch (wire_parse_host(buf, n, &wanted)) {
    case WIRE_SET_RATE:
        rate_hz = set_rate(wanted);
        send_info();
        break;
    case WIRE_REQUEST_INFO:
        send_info();
        break;
    default:
        break; /* bad CRC, bad COBS, unknown type: ignored, as SPEC section 5 asks */
    }
}

int main(void)
{
    board_init();
    DIDR0 = 0xFF; /* A0-A7 are analog only: their digital buffers would just draw current */
    DIDR2 = 0;
    ADCSRB = 0;
    ADCSRA = (1 << ADEN) | (1 << ADIE) | (1 << ADPS2) | (1 << ADPS1) | (1 << ADPS0); /* /128 */
    rate_hz = set_rate(PEDAL_DEFAULT_RATE_HZ);
    sei();
    send_info();
    for (;;) {
        board_sleep_unless(&scan_ready);
        if (board_host_pending)
            handle_host();
        if (!scan_ready)
            continue;
        uint16_t adc[PEDAL_CHANNELS];
        cli();
        for (uint8_t i = 0; i < PEDAL_CHANNELS; i++)
            adc[i] = ready[i];
        uint32_t t_us = ready_t_us;
        scan_ready = 0;
        sei();
        uint8_t body[WIRE_SAMPLE_BODY];
        uint8_t frame[WIRE_MAX_FRAME];
        wire_sample_body(body, seq, t_us, adc);
        seq++; /* spent even when the ring is full: the host counts the gap */
        board_send(frame, wire_frame(body, WIRE_SAMPLE_BODY, frame));
    }
}
