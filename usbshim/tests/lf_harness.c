/* Runs Debian's unmodified libfreenect against whatever libusb-1.0 the process gets (under
 * LD_PRELOAD, kinectd's stand-in) and captures what libfreenect delivers.
 * Usage: lf_harness OUTDIR FRAMES [11bit|mm|registered|rgb|packed|chain] [camera]
 * ("rgb": 11-bit depth and libfreenect's demosaiced RGB, saved as rgb-N.raw)
 * ("packed": packed 11-bit depth and Bayer, no conversion at all; "chain": registered depth
 *  and demosaiced RGB, every conversion libfreenect has; both for timing)
 * ("camera": open the camera alone, no motor commands)
 * OUTDIR "-" saves nothing (for timing: only libfreenect's own work differs between modes).
 * Writes OUTDIR/depth-N.raw (640x480 unpacked 11-bit, host-order u16), OUTDIR/bayer-N.raw
 * (640x480 GRBG), and prints device count, tilt state and frame counts. */
#include <libfreenect.h>
#include <stdio.h>
#include <stdlib.h>

static int depth_count, video_count, want;
static const char *outdir;

static void save(const char *kind, int index, uint32_t ts, const void *data, size_t size) {
    if (outdir[0] == '-' && outdir[1] == 0) return;
    char path[1024];
    snprintf(path, sizeof path, "%s/%s-%d.raw", outdir, kind, index);
    FILE *f = fopen(path, "wb");
    if (!f || fwrite(data, 1, size, f) != size) {
        fprintf(stderr, "cannot write %s\n", path);
        exit(5);
    }
    fclose(f);
    printf("%s %d ts %u\n", kind, index, ts);
}

static int packed_depth;

static void depth_cb(freenect_device *dev, void *depth, uint32_t ts) {
    (void)dev;
    if (depth_count < want)
        save("depth", depth_count++, ts, depth, packed_depth ? 640 * 480 * 11 / 8 : 640 * 480 * 2);
}

static int rgb_video;

static void video_cb(freenect_device *dev, void *video, uint32_t ts) {
    (void)dev;
    if (video_count < want) {
        if (rgb_video)
            save("rgb", video_count++, ts, video, 640 * 480 * 3);
        else
            save("bayer", video_count++, ts, video, 640 * 480);
    }
}

int main(int argc, char **argv) {
    if (argc < 3) return 1;
    outdir = argv[1];
    want = atoi(argv[2]);
    freenect_depth_format format = FREENECT_DEPTH_11BIT;
    if (argc > 3 && argv[3][0] == 'm') format = FREENECT_DEPTH_MM;
    if (argc > 3 && argv[3][0] == 'r' && argv[3][1] == 'e') format = FREENECT_DEPTH_REGISTERED;
    if (argc > 3 && argv[3][0] == 'c') format = FREENECT_DEPTH_REGISTERED;
    packed_depth = argc > 3 && argv[3][0] == 'p';
    if (packed_depth) format = FREENECT_DEPTH_11BIT_PACKED;
    rgb_video = argc > 3 && ((argv[3][0] == 'r' && argv[3][1] == 'g') || argv[3][0] == 'c');
    freenect_context *ctx;
    if (freenect_init(&ctx, NULL) < 0) return 2;
    freenect_set_log_level(ctx, FREENECT_LOG_WARNING);
    int camera_only = argc > 4 && argv[4][0] == 'c';
    freenect_select_subdevices(ctx, camera_only ? FREENECT_DEVICE_CAMERA
                                                : FREENECT_DEVICE_MOTOR | FREENECT_DEVICE_CAMERA);
    printf("devices %d\n", freenect_num_devices(ctx));
    freenect_device *dev;
    if (freenect_open_device(ctx, &dev, 0) < 0) return 3;
    freenect_set_depth_callback(dev, depth_cb);
    freenect_set_video_callback(dev, video_cb);
    freenect_set_depth_mode(dev, freenect_find_depth_mode(FREENECT_RESOLUTION_MEDIUM, format));
    freenect_set_video_mode(dev, freenect_find_video_mode(FREENECT_RESOLUTION_MEDIUM,
                                                      rgb_video ? FREENECT_VIDEO_RGB : FREENECT_VIDEO_BAYER));
    if (freenect_start_depth(dev) < 0 || freenect_start_video(dev) < 0) return 4;
    if (!camera_only && (freenect_set_tilt_degs(dev, 10) < 0 || freenect_set_led(dev, LED_RED) < 0))
        return 6;
    int loops = 0;
    while ((depth_count < want || video_count < want) && loops++ < 3000)
        if (freenect_process_events(ctx) < 0) return 7;
    if (!camera_only) {
        freenect_update_tilt_state(dev);
        freenect_raw_tilt_state *st = freenect_get_tilt_state(dev);
        printf("tilt %.1f accel %d %d %d\n", freenect_get_tilt_degs(st), st->accelerometer_x,
               st->accelerometer_y, st->accelerometer_z);
    }
    printf("frames depth %d video %d\n", depth_count, video_count);
    freenect_stop_depth(dev);
    freenect_stop_video(dev);
    freenect_close_device(dev);
    freenect_shutdown(ctx);
    return 0;
}
