/* nanoscan RT loop: template backend for a real converter card.
 *
 * Fill in the four functions for your ADC/DAC (a PCIe DAQ card, an FPGA's register
 * window mapped with mmap of /dev/uioN or /sys/bus/pci/.../resourceN, an SPI converter on
 * an SoC). Rules inside read/write (they run in the real-time cycle):
 *   - no malloc, no printf, no blocking system calls; map registers in card_open;
 *   - read_sensors returns the two sensor voltages of *this* period: either start the
 *     conversions here and poll the card's "done" bit (bounded), or let the card's own
 *     sample clock convert at the period start and read the latched result;
 *   - scale raw codes to volts here: v = (code - offset) * lsb_v (16 bit, +-10 V: lsb 305 uV);
 *   - write_drives converts u[2] volts to DAC codes (clip to the code range) and latches
 *     them, ideally with a simultaneous update of both channels;
 *   - return NS_RT_EIO on a converter error: the loop stops and writes zero drives.
 * Then pass `--backend card` to ns_rt_loop. Until filled in, open() refuses to run.
 */
#include "ns_rt_io.h"

#include <stddef.h>

typedef struct {
    volatile unsigned int *regs;   /* TODO: the card's register window */
    double adc_lsb_v, dac_lsb_v;
} card_ctx;

static card_ctx card;

static int card_open(void *ctx, double fs_hz)
{
    (void)ctx;
    (void)fs_hz;
    /* TODO: open and map the card, program its sample clock to fs_hz (or disable it
     * when the loop's clock_nanosleep paces the conversions), set ranges to +-10 V. */
    return NS_RT_ENOTIMPL;
}

static int card_read(void *ctx, double v[2])
{
    card_ctx *c = (card_ctx *)ctx;
    (void)c;
    /* TODO: v[0] = ((int16_t)c->regs[ADC0]) * c->adc_lsb_v; v[1] = ... */
    v[0] = 0.0;
    v[1] = 0.0;
    return NS_RT_ENOTIMPL;
}

static int card_write(void *ctx, const double u[2])
{
    card_ctx *c = (card_ctx *)ctx;
    (void)c;
    (void)u;
    /* TODO: c->regs[DAC0] = code(u[0]); c->regs[DAC1] = code(u[1]); c->regs[LATCH] = 1; */
    return NS_RT_ENOTIMPL;
}

static void card_close(void *ctx)
{
    (void)ctx;
    /* TODO: write 0 V to both DACs, unmap, close. */
}

void ns_rt_card_io(ns_rt_io *io);

void ns_rt_card_io(ns_rt_io *io)
{
    io->name = "card";
    io->ctx = &card;
    io->open = card_open;
    io->read_sensors = card_read;
    io->write_drives = card_write;
    io->close = card_close;
}
