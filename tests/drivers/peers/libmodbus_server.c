/* A Modbus TCP server on libmodbus, the independent peer of tests/drivers/test_modbus_libmodbus.py.
 *
 * usage: libmodbus_server --port P [--hr ADDR=SPEC[,SPEC...]]... [--ir ADDR=SPEC...]...
 *                         [--delay-ms N] [--exception ADDR:CODE] [--fault MODE]
 *
 * Listens on 127.0.0.1:P (the test picks a free port), prints "listening P", then serves any
 * number of clients (unit id ignored, as libmodbus's TCP backend does) from one select loop.
 * Holding and input registers 0..999. SPEC is one 16-bit word (decimal, -32768..65535, or 0x
 * hex). No typed values: libmodbus's modbus_set/get_float_* helpers changed meaning between
 * releases (libmodbus issues #358, #611, #665, #838), so the test writes IEEE 754 words by hand.
 *
 * Faults, at start or by a stdin command: a delay before every reply; an exception CODE
 * (modbus_reply_exception) for any request covering ADDR; MODE (FC 3/4 replies only):
 *   normal     libmodbus's reply
 *   count      a well-formed reply carrying one register fewer than asked
 *   bytecount  the byte count field says one register more than the data carries
 *   truncated  the first half of the reply, then the connection is closed
 *   partial    the first half of the reply, the connection left open (the rest never comes)
 *   hang       requests are read and never answered (SIGSTOP hangs the whole process)
 *
 * stdin commands, one line each, each answered by one line on stdout:
 *   get hr|ir ADDR N        -> "hr ADDR w0 w1 ..."   (decimal words)
 *   set hr|ir ADDR=SPEC,... -> "ok"
 *   delay MS | exception ADDR CODE | exception off | fault MODE -> "ok"
 *   stats                   -> "stats accepted N requests M"
 *   quit                    (exit 0; EOF on stdin too)
 * Every write (FC 6/16) answered is reported as "write ADDR w0 w1 ...". Errors: "error ...". */
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <signal.h>
#include <unistd.h>
#include <sys/select.h>
#include <sys/socket.h>
#include <modbus.h>

#define NREG 1000

enum fault { NORMAL, COUNT, BYTECOUNT, TRUNCATED, PARTIAL, HANG };
static const char *fault_names[] = {"normal", "count", "bytecount", "truncated", "partial", "hang", NULL};

static modbus_mapping_t *map;
static int delay_ms = 0, exc_addr = -1, exc_code = 0;
static enum fault fault = NORMAL;
static long accepted = 0, requests = 0;

static int parse_fault(const char *s)
{
    for (int i = 0; fault_names[i]; i++)
        if (strcmp(s, fault_names[i]) == 0)
            return i;
    return -1;
}

/* one SPEC (a word) into *reg: 0 on success */
static int parse_spec(const char *spec, uint16_t *reg)
{
    char *end;
    long w = strtol(spec, &end, 0);
    if (*spec == '\0' || *end || w < -32768 || w > 65535)
        return -1;
    *reg = (uint16_t)w;
    return 0;
}

/* "ADDR=SPEC,SPEC..." into the table: 0 on success */
static int set_registers(uint16_t *table, const char *arg)
{
    char buf[1024];
    char *end;
    snprintf(buf, sizeof buf, "%s", arg);
    char *eq = strchr(buf, '=');
    if (eq == NULL)
        return -1;
    *eq = '\0';
    long addr = strtol(buf, &end, 0);
    if (*end || addr < 0)
        return -1;
    for (char *spec = strtok(eq + 1, ","); spec; spec = strtok(NULL, ",")) {
        if (addr >= NREG || parse_spec(spec, &table[addr]) != 0)
            return -1;
        addr++;
    }
    return 0;
}

static uint16_t *table_of(const char *name)
{
    if (strcmp(name, "hr") == 0) return map->tab_registers;
    if (strcmp(name, "ir") == 0) return map->tab_input_registers;
    return NULL;
}

static void command(char *line)
{
    char op[16] = "", a[64] = "", b[64] = "";
    int n = sscanf(line, "%15s %63s %63s", op, a, b);
    uint16_t *t;
    if (n >= 1 && strcmp(op, "quit") == 0) {
        exit(0);
    } else if (n == 1 && strcmp(op, "stats") == 0) {
        printf("stats accepted %ld requests %ld\n", accepted, requests);
    } else if (n == 3 && strcmp(op, "get") == 0 && (t = table_of(a))) {
        int addr = atoi(b), count = 1;
        char *sp = strchr(line, ' ');
        sp = sp ? strchr(sp + 1, ' ') : NULL;
        sp = sp ? strchr(sp + 1, ' ') : NULL;
        if (sp) count = atoi(sp + 1);
        if (addr < 0 || count < 1 || addr + count > NREG) {
            printf("error range\n");
        } else {
            printf("%s %d", a, addr);
            for (int i = 0; i < count; i++)
                printf(" %u", t[addr + i]);
            printf("\n");
        }
    } else if (n == 3 && strcmp(op, "set") == 0 && (t = table_of(a))) {
        printf(set_registers(t, b) == 0 ? "ok\n" : "error spec %s\n", b);
    } else if (n == 2 && strcmp(op, "delay") == 0) {
        delay_ms = atoi(a);
        printf("ok\n");
    } else if (n == 2 && strcmp(op, "exception") == 0 && strcmp(a, "off") == 0) {
        exc_addr = -1;
        printf("ok\n");
    } else if (n == 3 && strcmp(op, "exception") == 0) {
        exc_addr = atoi(a);
        exc_code = atoi(b);
        printf("ok\n");
    } else if (n == 2 && strcmp(op, "fault") == 0 && parse_fault(a) >= 0) {
        fault = (enum fault)parse_fault(a);
        printf("ok\n");
    } else {
        printf("error unknown command: %s\n", line);
    }
}

static void put16(uint8_t *p, int v)
{
    p[0] = (uint8_t)(v >> 8);
    p[1] = (uint8_t)v;
}

/* A faulty reply to the FC 3/4 request q (MBAP header + PDU) on socket s: 0, or -1 when the
 * connection is to be closed. */
static int reply_faulty(int s, const uint8_t *q, int fc, int addr, int count)
{
    const uint16_t *t = (fc == 3 ? map->tab_registers : map->tab_input_registers) + addr;
    uint8_t r[7 + 2 + 2 * 126];
    int words = fault == COUNT ? count - 1 : count;
    int bytes = 2 * words;
    memcpy(r, q, 4);                                   /* transaction id, protocol 0 */
    put16(r + 4, 1 + 2 + bytes);                       /* length: unit, fc, byte count, data */
    r[6] = q[6];
    r[7] = (uint8_t)fc;
    r[8] = (uint8_t)(fault == BYTECOUNT ? bytes + 2 : bytes);
    for (int i = 0; i < words; i++)
        put16(r + 9 + 2 * i, t[i]);
    int len = 9 + bytes;
    if (fault == TRUNCATED || fault == PARTIAL) {
        send(s, r, (size_t)(len / 2), MSG_NOSIGNAL);
        return fault == TRUNCATED ? -1 : 0;
    }
    send(s, r, (size_t)len, MSG_NOSIGNAL);
    return 0;
}

/* One request from socket s: 0, or -1 when the connection is to be closed. */
static int serve(modbus_t *ctx, int s)
{
    uint8_t q[MODBUS_TCP_MAX_ADU_LENGTH];
    modbus_set_socket(ctx, s);
    int rc = modbus_receive(ctx, q);
    if (rc <= 0)
        return rc == 0 ? 0 : -1;                        /* 0: not for us (never in TCP) */
    requests++;
    int h = modbus_get_header_length(ctx);
    int fc = q[h], addr = (q[h + 1] << 8) | q[h + 2];
    int count = (fc == 3 || fc == 4 || fc == 16) ? (q[h + 3] << 8) | q[h + 4] : 1;
    if (fault == HANG)
        return 0;
    if (delay_ms > 0)
        usleep((useconds_t)delay_ms * 1000);
    if (exc_addr >= 0 && addr <= exc_addr && exc_addr < addr + count)
        return modbus_reply_exception(ctx, q, (unsigned)exc_code) < 0 ? -1 : 0;
    if (fault != NORMAL && (fc == 3 || fc == 4) && count >= 1 && addr + count <= NREG)
        return reply_faulty(s, q, fc, addr, count);
    if (modbus_reply(ctx, q, rc, map) < 0)
        return -1;
    if ((fc == 6 || fc == 16) && addr + count <= NREG) {
        printf("write %d", addr);
        for (int i = 0; i < count; i++)
            printf(" %u", map->tab_registers[addr + i]);
        printf("\n");
    }
    return 0;
}

int main(int argc, char **argv)
{
    int port = 0;
    map = modbus_mapping_new(0, 0, NREG, NREG);
    if (map == NULL) {
        fprintf(stderr, "mapping: %s\n", modbus_strerror(errno));
        return 1;
    }
    for (int i = 1; i < argc; i++) {
        const char *opt = argv[i], *val = i + 1 < argc ? argv[i + 1] : NULL;
        int bad = val == NULL;
        if (bad) {
        } else if (strcmp(opt, "--port") == 0) {
            port = atoi(val);
        } else if (strcmp(opt, "--hr") == 0 || strcmp(opt, "--ir") == 0) {
            bad = set_registers(table_of(opt + 2), val) != 0;
        } else if (strcmp(opt, "--delay-ms") == 0) {
            delay_ms = atoi(val);
        } else if (strcmp(opt, "--exception") == 0) {
            bad = sscanf(val, "%d:%d", &exc_addr, &exc_code) != 2;
        } else if (strcmp(opt, "--fault") == 0) {
            bad = parse_fault(val) < 0;
            fault = bad ? NORMAL : (enum fault)parse_fault(val);
        } else {
            bad = 1;
        }
        if (bad) {
            fprintf(stderr, "%s: bad option %s %s\n", argv[0], opt, val ? val : "");
            return 2;
        }
        i++;
    }
    if (port <= 0 || port > 65535) {
        fprintf(stderr, "usage: %s --port P [--hr ADDR=SPEC,...] [--ir ...] [--delay-ms N] "
                        "[--exception ADDR:CODE] [--fault MODE]\n", argv[0]);
        return 2;
    }
    signal(SIGPIPE, SIG_IGN);
    setvbuf(stdout, NULL, _IOLBF, 0);
    modbus_t *ctx = modbus_new_tcp("127.0.0.1", port);
    int server = ctx ? modbus_tcp_listen(ctx, 16) : -1;
    if (server < 0) {
        fprintf(stderr, "listen on 127.0.0.1:%d: %s\n", port, modbus_strerror(errno));
        return 1;
    }
    printf("listening %d\n", port);
    fd_set all;
    FD_ZERO(&all);
    FD_SET(0, &all);
    FD_SET(server, &all);
    int top = server;
    char line[2048];
    size_t used = 0;
    for (;;) {
        fd_set ready = all;
        if (select(top + 1, &ready, NULL, NULL, NULL) < 0) {
            if (errno == EINTR)
                continue;
            perror("select");
            return 1;
        }
        if (FD_ISSET(0, &ready)) {
            ssize_t got = read(0, line + used, sizeof line - 1 - used);
            if (got <= 0)
                return 0;                               /* the test is gone */
            used += (size_t)got;
            line[used] = '\0';
            char *nl;
            while ((nl = strchr(line, '\n')) != NULL) {
                *nl = '\0';
                command(line);
                used -= (size_t)(nl + 1 - line);
                memmove(line, nl + 1, used + 1);
            }
            if (used == sizeof line - 1)
                used = 0;                               /* an overlong line: dropped */
        }
        if (FD_ISSET(server, &ready)) {
            int c = accept(server, NULL, NULL);
            if (c >= 0) {
                accepted++;
                if (c < FD_SETSIZE) {
                    FD_SET(c, &all);
                    top = c > top ? c : top;
                } else {
                    close(c);
                }
            }
        }
        for (int s = server + 1; s <= top; s++) {
            if (s == server || !FD_ISSET(s, &ready) || !FD_ISSET(s, &all))
                continue;
            if (serve(ctx, s) < 0) {
                close(s);
                FD_CLR(s, &all);
            }
        }
    }
}
