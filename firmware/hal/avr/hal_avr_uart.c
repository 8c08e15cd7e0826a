/* ATmega1284P HAL: USART0, 115200 8N1, interrupt-driven rings (hal.h). */
#include "../hal.h"
#include "hal_avr.h"

#include <avr/interrupt.h>
#include <avr/io.h>
#include <string.h>
#include <util/atomic.h>

/* The baud rate is exact: no error to add to the host adapter's. */
typedef char baud_is_exact[(HAL_F_CPU % (16UL * HAL_UART_BAUD)) == 0 ? 1 : -1];

/* u8 indices into 256-byte rings wrap by themselves; one slot stays empty. */
typedef char ring_sizes_are_256[(HAL_UART_RX_SIZE == 256u && HAL_UART_TX_SIZE == 256u) ? 1 : -1];

static uint8_t rx_buf[HAL_UART_RX_SIZE];
static volatile uint8_t rx_head; /* written by the ISR */
static volatile uint8_t rx_tail; /* written by the main loop */
static volatile uint16_t rx_dropped;

static uint8_t tx_buf[HAL_UART_TX_SIZE];
static volatile uint8_t tx_head; /* written by the main loop */
static volatile uint8_t tx_tail; /* written by the ISR */

void hal_uart_init(void)
{
    /* 250000 baud: 20 MHz / (16 * (4 + 1)), exact (0 %); FTDI adapters make it exactly too
     * (3 MHz / 12). 115200 is not: -1.36 % here, against the +-1.5 % an U2X receiver
     * tolerates (docs/protocol.md, "Baud rate"). Normal speed (U2X = 0): 16 samples a bit,
     * +-2.0 % recommended receiver tolerance, all of it margin. Twice 115200 also halves
     * the time an IMU_DATA spends on the wire (0.84 ms), which the attitude loop feels. */
    UCSR0A = 0u; /* U2X off, before UBRR0: simavr derives the baud rate on the UBRR write */
    UBRR0 = HAL_UART_UBRR;
    UCSR0C = (uint8_t)((1u << UCSZ01) | (1u << UCSZ00)); /* 8N1 */
    UCSR0B = (uint8_t)((1u << RXCIE0) | (1u << RXEN0) | (1u << TXEN0));
}

ISR(USART0_RX_vect)
{
    uint8_t status = UCSR0A;
    uint8_t byte = UDR0;
    if (status & (1u << DOR0)) {
        rx_dropped++; /* the hardware lost a byte before this one */
    }
    uint8_t next = (uint8_t)(rx_head + 1u);
    if (next == rx_tail) {
        rx_dropped++;
        return;
    }
    rx_buf[rx_head] = byte;
    rx_head = next;
}

ISR(USART0_UDRE_vect)
{
    uint8_t tail = tx_tail;
    if (tail == tx_head) {
        UCSR0B &= (uint8_t)~(1u << UDRIE0); /* empty: stop until the next write */
        return;
    }
    UDR0 = tx_buf[tail];
    tx_tail = (uint8_t)(tail + 1u);
}

bool hal_avr_uart_rx_pending(void)
{
    return rx_head != rx_tail;
}

size_t hal_uart_read(uint8_t *buf, size_t max)
{
    size_t n = 0;
    uint8_t tail = rx_tail;
    while (n < max && tail != rx_head) {
        buf[n++] = rx_buf[tail];
        tail = (uint8_t)(tail + 1u);
    }
    rx_tail = tail;
    return n;
}

bool hal_uart_write(const uint8_t *buf, size_t n)
{
    uint8_t head = tx_head;
    uint8_t used = (uint8_t)(head - tx_tail);
    if (n > (size_t)(HAL_UART_TX_SIZE - 1u - used)) {
        return false;
    }
    for (size_t i = 0; i < n; ++i) {
        tx_buf[head] = buf[i];
        head = (uint8_t)(head + 1u);
    }
    tx_head = head;
    /* lds/ori/sts is not atomic; the only concurrent change is the UDRE ISR
     * clearing UDRIE0 on an empty ring, and undoing that is what we want. */
    UCSR0B |= (uint8_t)(1u << UDRIE0);
    return true;
}

uint16_t hal_uart_rx_dropped(void)
{
    uint16_t n;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
    {
        n = rx_dropped;
    }
    return n;
}
