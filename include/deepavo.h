/*
 * deepavo C ABI: a streaming monocular visual odometer (frames in, KITTI poses out).
 *
 * Conventions
 * - Every call returns a `DeepavoStatus`; on anything but `DEEPAVO_STATUS_OK`,
 *   `deepavo_last_error()` says what went wrong, naming the argument or file.
 * - No Rust panic crosses the boundary: each entry catches it and returns
 *   `DEEPAVO_STATUS_PANIC`, silently (the library prints nothing, also then).
 * - Null pointers, out-of-range enums and impossible frame layouts are errors, not crashes.
 *   A pointer that is not null must point at what the call documents (the library cannot
 *   check the length of a C buffer).
 *
 * Threads
 * An odometer may be created on one thread and used on another, but calls on one odometer
 * must not overlap: serialise them (one thread per odometer is the simple rule). A call
 * that overlaps another on the same odometer does nothing and returns
 * `DEEPAVO_STATUS_BUSY`. Different
 * odometers may run on different threads at the same time. The last-error message is per
 * thread.
 *
 * Memory
 * The caller owns every buffer it passes in; the library copies frame pixels during
 * `deepavo_odometer_push` and keeps no pointer to them. The odometer is the library's until
 * `deepavo_odometer_destroy`. Strings the library returns are the library's: the
 * description lives until the odometer is destroyed, the last-error message until the next
 * deepavo call on the same thread. Never free them.
 */


#ifndef DEEPAVO_H
#define DEEPAVO_H

/* Generated from capi/src/lib.rs by cbindgen; do not edit. Regenerate with
 * DEEPAVO_BLESS=1 cargo test --release -p deepavo-capi --test header */

#include <stddef.h>
#include <stdint.h>

// A hardware GPU if there is one, else the CPU backend (also when the only adapter is a
// software rasteriser such as llvmpipe: the CPU backend is faster there).
#define DEEPAVO_BACKEND_AUTO 0

// The GPU adapter; none is an error.
#define DEEPAVO_BACKEND_GPU 1

// The CPU backend.
#define DEEPAVO_BACKEND_CPU 2

// The weight-free flow the pose model was trained with (recommended; dense inverse search
// for the shipped model).
#define DEEPAVO_FLOW_MODEL 0

// TV-L1, the odometry preset (quarter-resolution solve with the coarse search).
#define DEEPAVO_FLOW_ODOMETRY 1

// TV-L1, the full-resolution preset of `deepavo flow --method tvl1 --preset accurate`.
#define DEEPAVO_FLOW_ACCURATE 2

// Dense inverse search with its default parameters (`deepavo flow`'s default).
#define DEEPAVO_FLOW_DIS 3

// Interleaved 8-bit R, G, B.
#define DEEPAVO_PIXELS_RGB8 0

// One 8-bit grey sample per pixel.
#define DEEPAVO_PIXELS_GREY8 1

// What a call did. Zero is success.
typedef enum {
  // The call succeeded.
  DEEPAVO_STATUS_OK = 0,
  // A required pointer argument was null.
  DEEPAVO_STATUS_NULL_POINTER = 1,
  // An argument is out of range: an unknown enum value, a frame size or stride that does
  // not fit, a frame whose size differs from the sequence's first frame.
  DEEPAVO_STATUS_INVALID_ARGUMENT = 2,
  // A file could not be read (missing, unreadable).
  DEEPAVO_STATUS_FILE = 3,
  // A weights file is not a valid pose model.
  DEEPAVO_STATUS_WEIGHTS = 4,
  // The GPU backend failed (no adapter for DEEPAVO_BACKEND_GPU, a device error).
  DEEPAVO_STATUS_GPU = 5,
  // `deepavo_odometer_last_step` before the second frame of a sequence.
  DEEPAVO_STATUS_NO_STEP = 6,
  // An internal error (a caught panic); the message says where. Please report it.
  DEEPAVO_STATUS_PANIC = 7,
  // Another call on the same odometer is running on another thread. Calls on one
  // odometer must not overlap; this call did nothing.
  DEEPAVO_STATUS_BUSY = 8,
} DeepavoStatus;

// An opaque streaming odometer (create, push frames, read poses, destroy).
typedef struct DeepavoOdometer DeepavoOdometer;

// One frame-to-frame step of the odometer.
typedef struct {
  // Distance travelled between the two frames, metres.
  double delta_p_m;
  // Yaw change between the two frames, radians (positive turns from +z towards -x).
  double delta_phi_rad;
} DeepavoStep;

#ifdef __cplusplus
extern "C" {
#endif // __cplusplus

// The library's version, "MAJOR.MINOR.PATCH" (the same as the engine's and the Python
// package's). The string is static: never free it.
const char *deepavo_version(void);

// The message of the last failed deepavo call on this thread ("" after a success). The
// string is the library's and stays valid until the next deepavo call on this thread.
const char *deepavo_last_error(void);

// Creates an odometer.
//
// - `weights_path`: a pose model (safetensors, weights_format/README.md), or NULL for the
//   shipped model built into the library.
// - `backend`: DEEPAVO_BACKEND_AUTO, _GPU or _CPU.
// - `flow_preset`: DEEPAVO_FLOW_MODEL (recommended), _DIS, _ODOMETRY or _ACCURATE.
// - `out`: receives the odometer (NULL on failure); destroy it with deepavo_odometer_destroy.
//
// # Safety
// `weights_path` is NULL or a NUL-terminated string; `out` is NULL or points at writable
// storage for one pointer.
DeepavoStatus deepavo_odometer_create(const char *weights_path,
                                      uint32_t backend,
                                      uint32_t flow_preset,
                                      DeepavoOdometer **out);

// Pushes the next frame of the sequence and, from the second frame on, computes the step
// from the previous frame (read it with deepavo_odometer_last_step) and advances the pose.
//
// - `pixels`: `height` rows of `width` pixels, row r starting at byte r * `row_stride`.
// - `format`: DEEPAVO_PIXELS_RGB8 (3 bytes per pixel) or DEEPAVO_PIXELS_GREY8 (1 byte).
// - Every frame of a sequence has the first frame's size; frames are resized to the model's
//   input size (bilinear) when they differ from it.
// - `has_step`: NULL, or receives 1 when a step was computed, 0 for a sequence's first frame.
//
// # Safety
// `odometer` comes from deepavo_odometer_create; `pixels` is NULL or points at
// `row_stride * (height - 1) + width * bytes_per_pixel` readable bytes; `has_step` is NULL
// or writable.
DeepavoStatus deepavo_odometer_push(DeepavoOdometer *odometer,
                                    const uint8_t *pixels,
                                    uint32_t width,
                                    uint32_t height,
                                    size_t row_stride,
                                    uint32_t format,
                                    int32_t *has_step);

// deepavo_odometer_push of a frame taken at `time_s` seconds (finite, and increasing
// within a sequence: a smaller or equal time is DEEPAVO_STATUS_INVALID_ARGUMENT and changes
// nothing). The time is what deepavo_odometer_tum_line writes.
//
// # Safety
// As deepavo_odometer_push.
DeepavoStatus deepavo_odometer_push_timed(DeepavoOdometer *odometer,
                                          const uint8_t *pixels,
                                          uint32_t width,
                                          uint32_t height,
                                          size_t row_stride,
                                          uint32_t format,
                                          double time_s,
                                          int32_t *has_step);

// Writes the last frame's pose as a TUM line (`timestamp tx ty tz qx qy qz qw`, no newline,
// NUL-terminated) into `buffer` of `length` bytes. The frames must have been pushed with
// deepavo_odometer_push_timed; a buffer too short is DEEPAVO_STATUS_INVALID_ARGUMENT and
// the message says how many bytes it needs (256 always suffice).
//
// # Safety
// `odometer` comes from deepavo_odometer_create; `buffer` is NULL or points at `length`
// writable bytes.
DeepavoStatus deepavo_odometer_tum_line(const DeepavoOdometer *odometer,
                                        char *buffer,
                                        size_t length);

// The step of the last frame pair; DEEPAVO_STATUS_NO_STEP before a sequence's second frame.
//
// # Safety
// `odometer` comes from deepavo_odometer_create; `out` is NULL or writable.
DeepavoStatus deepavo_odometer_last_step(const DeepavoOdometer *odometer, DeepavoStep *out);

// The pose of the last frame relative to the sequence's first frame: a 3x4 row-major
// [R | t] in KITTI camera axes (x right, y down, z forward), as one line of a KITTI pose
// file. The identity before any step.
//
// # Safety
// `odometer` comes from deepavo_odometer_create; `pose_3x4` is NULL or points at 12
// writable doubles.
DeepavoStatus deepavo_odometer_pose(const DeepavoOdometer *odometer, double *pose_3x4);

// Frames pushed since the start of the sequence.
//
// # Safety
// `odometer` comes from deepavo_odometer_create; `out` is NULL or writable.
DeepavoStatus deepavo_odometer_frames(const DeepavoOdometer *odometer, size_t *out);

// Starts a new sequence: the next frame is frame 0, at the identity, and may have any size.
//
// # Safety
// `odometer` comes from deepavo_odometer_create.
DeepavoStatus deepavo_odometer_reset(DeepavoOdometer *odometer);

// Which backend and adapter run the odometer, e.g. "CPU backend (dis flow)", and
// why DEEPAVO_BACKEND_AUTO took the CPU backend when it did (the library prints nothing).
// The string is the odometer's: valid until deepavo_odometer_destroy, never freed by the
// caller.
//
// # Safety
// `odometer` comes from deepavo_odometer_create; `out` is NULL or writable.
DeepavoStatus deepavo_odometer_describe(const DeepavoOdometer *odometer, const char **out);

// Destroys an odometer and frees everything it holds. NULL is accepted and does nothing.
//
// # Safety
// `odometer` is NULL or comes from deepavo_odometer_create and is not used afterwards.
DeepavoStatus deepavo_odometer_destroy(DeepavoOdometer *odometer);

#ifdef __cplusplus
}  // extern "C"
#endif  // __cplusplus

#endif  /* DEEPAVO_H */
