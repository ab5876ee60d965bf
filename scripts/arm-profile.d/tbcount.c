/* Counts executed instructions per guest program counter from a QEMU trace of
 * `-d in_asm,exec,nochain` (no -singlestep: each translation block runs at full
 * speed): the in_asm listing gives each block's instruction addresses, every exec
 * line one run of a block; prints "count pc" per instruction, as pccount.c does
 * for a -singlestep trace (scripts/firmware-profile, report.py). Reads the trace
 * on stdin (a FIFO). A block retranslated keeps its latest listing. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#define SLOTS (1u << 20)
#define MAXI 512
static unsigned keys[SLOTS];
static unsigned long long counts[SLOTS];
static unsigned short ninsn[SLOTS];
static unsigned *insns[SLOTS];
static unsigned slot(unsigned pc) {
    unsigned h = (pc * 2654435761u) & (SLOTS - 1);
    while (keys[h] && keys[h] != pc) h = (h + 1) & (SLOTS - 1);
    keys[h] = pc;
    return h;
}
int main(void) {
    char line[1024];
    unsigned cur[MAXI]; int n = 0, in = 0;
    while (fgets(line, sizeof line, stdin)) {
        if (!strncmp(line, "IN:", 3)) { in = 1; n = 0; continue; }
        if (in) {
            if (line[0] == '0' && line[1] == 'x') {
                if (n < MAXI) cur[n++] = (unsigned)strtoul(line, NULL, 16);
                continue;
            }
            if (n > 0) {
                unsigned h = slot(cur[0]);
                free(insns[h]);
                insns[h] = malloc(n * sizeof(unsigned));
                memcpy(insns[h], cur, n * sizeof(unsigned));
                ninsn[h] = n;
            }
            in = 0; n = 0;
        }
        if (!strncmp(line, "Trace", 5)) {
            char *p = strchr(line, '[');
            if (!p || !(p = strchr(p, '/'))) continue;
            unsigned pc = (unsigned)strtoul(p + 1, NULL, 16);
            counts[slot(pc)]++;
        }
    }
    /* per-instruction */
    for (unsigned i = 0; i < SLOTS; i++) {
        if (!keys[i] || !counts[i]) continue;
        if (!insns[i]) { printf("%llu %x\n", counts[i], keys[i]); continue; }
        for (int k = 0; k < ninsn[i]; k++) printf("%llu %x\n", counts[i], insns[i][k]);
    }
    return 0;
}
