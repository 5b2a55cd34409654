/*
 * Standalone replay driver (host only): runs the generated ISR over a file of
 * recorded inputs and writes its outputs, so sanitizer builds
 * (-fsanitize=undefined,address) and other hosts can check the ISR without
 * Python in the process.
 *
 *   replay IN OUT      IN: int16 pairs (error, reference), native byte order
 *                      OUT: int16 pairs (vcm, pzt), one per input pair
 *
 * Build: cc -std=c99 -DSG_PREFIX=servo '-DSG_HEADER="servo.h"' -I<gen> -I<runtime> \
 *           replay_main.c <gen>/servo.c -o replay
 */
#include <stdint.h>
#include <stdio.h>

#include SG_HEADER

#define SG_CAT2(a, b) a##b
#define SG_CAT(a, b) SG_CAT2(a, b)
#define SG_FN(name) SG_CAT(SG_PREFIX, name)
#define SG_TYPE(name) SG_CAT(SG_PREFIX, name)

int main(int argc, char **argv)
{
    FILE *in_file;
    FILE *out_file;
    SG_TYPE(_state_t) state;
    SG_TYPE(_in_t) in;
    SG_TYPE(_out_t) out;
    int16_t pair[2];
    long count = 0;

    if (argc != 3) {
        fprintf(stderr, "usage: %s IN OUT\n", argv[0]);
        return 2;
    }
    in_file = fopen(argv[1], "rb");
    out_file = fopen(argv[2], "wb");
    if (in_file == NULL || out_file == NULL) {
        fprintf(stderr, "%s: cannot open %s\n", argv[0], in_file == NULL ? argv[1] : argv[2]);
        return 2;
    }
    SG_FN(_init)(&state);
    while (fread(pair, sizeof pair[0], 2, in_file) == 2) {
        in.error = pair[0];
        in.reference = pair[1];
        SG_FN(_step)(&state, &in, &out);
        pair[0] = out.vcm;
        pair[1] = out.pzt;
        if (fwrite(pair, sizeof pair[0], 2, out_file) != 2) {
            fprintf(stderr, "%s: write failed\n", argv[0]);
            return 1;
        }
        ++count;
    }
    fclose(in_file);
    if (fclose(out_file) != 0) {
        return 1;
    }
    fprintf(stderr, "%ld samples\n", count);
    return 0;
}
