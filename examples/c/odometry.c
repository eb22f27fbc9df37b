/* Visual odometry over a list of frames through deepavo's C ABI (include/deepavo.h).
 *
 *   odometry [--backend auto|gpu|cpu] [--weights FILE] [--pad N] FRAME.ppm...
 *       prints one KITTI pose line (12 numbers, 3x4 row-major) per frame to stdout;
 *       frames are binary PPM (P6, RGB) or PGM (P5, grey) with maxval 255; --pad N hands
 *       each row to the library with N extra bytes of stride.
 *   odometry --check-errors
 *       checks that a null pointer, a wrong frame size and a missing weights file each
 *       return an error status with a message; exits 0 when they do.
 *
 * Build (from the repository root, after `cargo build --release -p deepavo-capi`):
 *   cc -O2 -Iinclude examples/c/odometry.c -Ltarget/release -ldeepavo \
 *      -Wl,-rpath,"$PWD/target/release" -o odometry
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "deepavo.h"

static int fail(const char *what, DeepavoStatus status) {
    fprintf(stderr, "odometry: %s failed (status %d): %s\n", what, (int)status, deepavo_last_error());
    return 1;
}

/* Reads one whitespace-separated header number of a PNM file, skipping comments. */
static int pnm_number(FILE *f, unsigned *out) {
    int c = fgetc(f);
    while (c == ' ' || c == '\t' || c == '\n' || c == '\r' || c == '#') {
        if (c == '#') {
            while (c != '\n' && c != EOF) c = fgetc(f);
        }
        c = fgetc(f);
    }
    if (c < '0' || c > '9') return 0;
    unsigned v = 0;
    while (c >= '0' && c <= '9') {
        if (v > 100000) return 0;
        v = v * 10 + (unsigned)(c - '0');
        c = fgetc(f);
    }
    *out = v; /* the one whitespace byte after maxval is consumed here */
    return 1;
}

/* Loads a P6 or P5 file with maxval 255; rows are `stride` bytes apart. */
static unsigned char *load_pnm(const char *path, unsigned *w, unsigned *h, uint32_t *format, size_t pad,
                               size_t *stride) {
    FILE *f = fopen(path, "rb");
    if (!f) {
        fprintf(stderr, "odometry: cannot open %s\n", path);
        return NULL;
    }
    char magic[2];
    unsigned maxval = 0;
    if (fread(magic, 1, 2, f) != 2 || magic[0] != 'P' || (magic[1] != '6' && magic[1] != '5') ||
        !pnm_number(f, w) || !pnm_number(f, h) || !pnm_number(f, &maxval) || maxval != 255 || *w == 0 ||
        *h == 0) {
        fprintf(stderr, "odometry: %s is not a binary PPM/PGM with maxval 255\n", path);
        fclose(f);
        return NULL;
    }
    size_t channels = magic[1] == '6' ? 3 : 1;
    *format = channels == 3 ? DEEPAVO_PIXELS_RGB8 : DEEPAVO_PIXELS_GREY8;
    size_t row = (size_t)*w * channels;
    *stride = row + pad;
    unsigned char *pixels = calloc((size_t)*h, *stride);
    for (unsigned r = 0; pixels && r < *h; r++) {
        if (fread(pixels + r * *stride, 1, row, f) != row) {
            fprintf(stderr, "odometry: %s is truncated\n", path);
            free(pixels);
            pixels = NULL;
        }
    }
    fclose(f);
    return pixels;
}

static int expect_error(const char *what, DeepavoStatus status, DeepavoStatus expected) {
    const char *message = deepavo_last_error();
    if (status != expected || message == NULL || message[0] == '\0') {
        fprintf(stderr, "odometry: %s: status %d (expected %d), message '%s'\n", what, (int)status, (int)expected,
                message ? message : "(null)");
        return 1;
    }
    printf("%s -> status %d: %s\n", what, (int)status, message);
    return 0;
}

static int check_errors(void) {
    int failures = 0;
    DeepavoOdometer *odo = NULL;
    failures += expect_error("create with out = NULL",
                             deepavo_odometer_create(NULL, DEEPAVO_BACKEND_CPU, DEEPAVO_FLOW_MODEL, NULL),
                             DEEPAVO_STATUS_NULL_POINTER);
    failures += expect_error(
        "create with a missing weights file",
        deepavo_odometer_create("no/such/weights.safetensors", DEEPAVO_BACKEND_CPU, DEEPAVO_FLOW_MODEL, &odo),
        DEEPAVO_STATUS_FILE);
    if (odo != NULL) {
        fprintf(stderr, "odometry: a failed create left a handle\n");
        failures++;
    }
    DeepavoStatus status = deepavo_odometer_create(NULL, DEEPAVO_BACKEND_CPU, DEEPAVO_FLOW_MODEL, &odo);
    if (status != DEEPAVO_STATUS_OK) return fail("deepavo_odometer_create", status);
    unsigned char frame[64 * 48 * 3] = {0};
    failures += expect_error("push with pixels = NULL",
                             deepavo_odometer_push(odo, NULL, 64, 48, 64 * 3, DEEPAVO_PIXELS_RGB8, NULL),
                             DEEPAVO_STATUS_NULL_POINTER);
    failures += expect_error("push with a stride shorter than a row",
                             deepavo_odometer_push(odo, frame, 64, 48, 64, DEEPAVO_PIXELS_RGB8, NULL),
                             DEEPAVO_STATUS_INVALID_ARGUMENT);
    failures += expect_error("push with a zero height",
                             deepavo_odometer_push(odo, frame, 64, 0, 64 * 3, DEEPAVO_PIXELS_RGB8, NULL),
                             DEEPAVO_STATUS_INVALID_ARGUMENT);
    status = deepavo_odometer_push(odo, frame, 64, 48, 64 * 3, DEEPAVO_PIXELS_RGB8, NULL);
    if (status != DEEPAVO_STATUS_OK) return fail("deepavo_odometer_push", status);
    failures += expect_error("push a frame of another size than the first",
                             deepavo_odometer_push(odo, frame, 32, 48, 32 * 3, DEEPAVO_PIXELS_RGB8, NULL),
                             DEEPAVO_STATUS_INVALID_ARGUMENT);
    DeepavoStep step;
    failures += expect_error("last step after one frame", deepavo_odometer_last_step(odo, &step),
                             DEEPAVO_STATUS_NO_STEP);
    failures += expect_error("pose into NULL", deepavo_odometer_pose(odo, NULL), DEEPAVO_STATUS_NULL_POINTER);
    failures += expect_error("pose of a NULL odometer", deepavo_odometer_pose(NULL, NULL),
                             DEEPAVO_STATUS_NULL_POINTER);
    deepavo_odometer_destroy(odo);
    if (deepavo_odometer_destroy(NULL) != DEEPAVO_STATUS_OK) failures++;
    return failures == 0 ? 0 : 1;
}

int main(int argc, char **argv) {
    uint32_t backend = DEEPAVO_BACKEND_AUTO;
    const char *weights = NULL;
    size_t pad = 0;
    int first = 1;
    for (; first < argc && strncmp(argv[first], "--", 2) == 0; first++) {
        if (strcmp(argv[first], "--check-errors") == 0) return check_errors();
        if (first + 1 >= argc) break;
        if (strcmp(argv[first], "--backend") == 0) {
            const char *b = argv[++first];
            if (strcmp(b, "auto") == 0) {
                backend = DEEPAVO_BACKEND_AUTO;
            } else if (strcmp(b, "gpu") == 0) {
                backend = DEEPAVO_BACKEND_GPU;
            } else if (strcmp(b, "cpu") == 0) {
                backend = DEEPAVO_BACKEND_CPU;
            } else {
                fprintf(stderr, "odometry: --backend %s: expected auto, gpu or cpu\n", b);
                return 2;
            }
        } else if (strcmp(argv[first], "--weights") == 0) {
            weights = argv[++first];
        } else if (strcmp(argv[first], "--pad") == 0) {
            pad = (size_t)strtoul(argv[++first], NULL, 10);
        } else {
            break;
        }
    }
    if (first >= argc) {
        fprintf(stderr, "usage: odometry [--backend auto|gpu|cpu] [--weights FILE] [--pad N] FRAME.ppm...\n"
                        "       odometry --check-errors\n");
        return 2;
    }
    DeepavoOdometer *odo = NULL;
    DeepavoStatus status = deepavo_odometer_create(weights, backend, DEEPAVO_FLOW_MODEL, &odo);
    if (status != DEEPAVO_STATUS_OK) return fail("deepavo_odometer_create", status);
    const char *description = NULL;
    deepavo_odometer_describe(odo, &description);
    fprintf(stderr, "odometry: %d frames on %s\n", argc - first, description);
    int rc = 0;
    for (int i = first; i < argc && rc == 0; i++) {
        unsigned w, h;
        uint32_t format;
        size_t stride;
        unsigned char *pixels = load_pnm(argv[i], &w, &h, &format, pad, &stride);
        if (!pixels) {
            rc = 1;
            break;
        }
        status = deepavo_odometer_push(odo, pixels, w, h, stride, format, NULL);
        free(pixels);
        double pose[12];
        if (status == DEEPAVO_STATUS_OK) status = deepavo_odometer_pose(odo, pose);
        if (status != DEEPAVO_STATUS_OK) {
            rc = fail(argv[i], status);
            break;
        }
        for (int k = 0; k < 12; k++) printf(k < 11 ? "%.9e " : "%.9e\n", pose[k]);
    }
    deepavo_odometer_destroy(odo);
    return rc;
}
