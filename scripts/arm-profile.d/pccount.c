/* Counts `qemu-arm -d exec,nochain -singlestep` trace lines per guest program
 * counter (the second field inside the brackets) and prints "count pc" lines.
 * Reads the trace on stdin (a FIFO: the trace of one inference is tens of GB). */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define SLOTS (1u << 22)
static unsigned keys[SLOTS];
static unsigned long long counts[SLOTS];

int main(void) {
    char line[512];
    while (fgets(line, sizeof line, stdin)) {
        char *p = strchr(line, '[');
        if (!p || !(p = strchr(p, '/'))) continue;
        unsigned pc = (unsigned)strtoul(p + 1, NULL, 16);
        unsigned h = (pc * 2654435761u) & (SLOTS - 1);
        while (keys[h] && keys[h] != pc) h = (h + 1) & (SLOTS - 1);
        keys[h] = pc;
        counts[h]++;
    }
    for (unsigned i = 0; i < SLOTS; i++)
        if (keys[i]) printf("%llu %x\n", counts[i], keys[i]);
    return 0;
}
