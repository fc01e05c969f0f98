/* A Modbus TCP client on libmodbus, for tests/interfaces/test_modbus_peers.py.
 *
 * usage: libmodbus_client PORT
 * Runs fixed requests against 127.0.0.1:PORT (one loop, its mode writable, as the test
 * configures the view) and prints one line per request: NAME OK VALUE... or NAME EXC CODE
 * (the Modbus exception code libmodbus decoded into errno), or NAME ERR message. */
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <modbus.h>

static void report(const char *name, int rc, const uint16_t *regs, int n)
{
    if (rc < 0) {
        if (errno > MODBUS_ENOBASE && errno <= EMBXGTAR)
            printf("%s EXC %d\n", name, errno - MODBUS_ENOBASE);
        else
            printf("%s ERR %s\n", name, modbus_strerror(errno));
        return;
    }
    printf("%s OK", name);
    for (int i = 0; i < n; i++)
        printf(" %u", regs[i]);
    printf("\n");
}

int main(int argc, char **argv)
{
    if (argc != 2) {
        fprintf(stderr, "usage: %s PORT\n", argv[0]);
        return 2;
    }
    modbus_t *ctx = modbus_new_tcp("127.0.0.1", atoi(argv[1]));
    if (ctx == NULL || modbus_connect(ctx) != 0) {
        fprintf(stderr, "connect: %s\n", modbus_strerror(errno));
        return 1;
    }
    modbus_set_response_timeout(ctx, 3, 0);
    uint16_t regs[125];
    uint8_t bits[8];
    const int mode = 110;                 /* loop 0's mode register */

    modbus_set_slave(ctx, 1);
    report("header", modbus_read_registers(ctx, 0, 2, regs), regs, 2);
    report("input", modbus_read_input_registers(ctx, 0, 2, regs), regs, 2);
    report("largest", modbus_read_registers(ctx, 0, 125, regs), regs, 1);
    report("past_map", modbus_read_registers(ctx, 131, 2, regs), regs, 0);
    report("write_mode", modbus_write_register(ctx, mode, 1), regs, 0);
    report("write_bad_mode", modbus_write_register(ctx, mode, 9), regs, 0);
    report("write_read_only", modbus_write_register(ctx, 0, 1), regs, 0);
    uint16_t two[2] = {1, 1};
    report("write_two", modbus_write_registers(ctx, mode, 2, two), regs, 0);
    report("coils", modbus_read_bits(ctx, 0, 1, bits), regs, 0);
    report("discrete", modbus_read_input_bits(ctx, 0, 1, bits), regs, 0);
    report("write_coil", modbus_write_bit(ctx, 0, 1), regs, 0);
    report("read_write", modbus_write_and_read_registers(ctx, mode, 1, two, 0, 1, regs), regs, 0);
    uint8_t id[64];
    report("report_id", modbus_report_slave_id(ctx, sizeof id, id), regs, 0);
    modbus_set_slave(ctx, MODBUS_TCP_SLAVE);   /* 0xFF */
    report("unit_ff", modbus_read_registers(ctx, 0, 1, regs), regs, 1);
    modbus_set_slave(ctx, 7);
    report("unit_7", modbus_read_registers(ctx, 0, 1, regs), regs, 0);

    modbus_close(ctx);
    modbus_free(ctx);
    return 0;
}
