# The virtual rig through the real drivers: the PTP camera driver talks to an
# emulated still camera, and the patterns are drawn in GLFW windows.
#
# Needs an X display: the patterns are real OpenGL windows. Without a desktop
# (CI, a server) run it under Xvfb, on one wide virtual screen:
#
#   xvfb-run -s "-screen 0 1280x400x24" rigctl start-session --profile configs/virtual-ptp.yaml
#
# Like configs/virtual.yaml it ends in a matte and a composite PNG, but every
# frame goes through the whole PTP stack (pyusb, transactions, capture events,
# GetObject, a 16-bit PNG decoded) and every pattern through GLFW, OpenGL and
# the X server. The emulated camera photographs what the windows really have
# on screen (read back from X, one texel = one pixel here) through the virtual
# rig's ray-traced light transport, with the object in place or not as the
# virtual operator left it.
#
# object              what is photographed, naming each session that does not
#                     name its own (`rigctl start-session --object`).
# monitors            the faces, backdrop first. `driver: glfw` draws the pattern
#                     in a window; `role` also names the face of the virtual rig
#                     that window lights (back = backdrop, left/right = sidedrops).
#   position          the window's top-left corner on the screen: three 64x64
#                     borderless windows side by side on one wide screen.
#   resolution        [width, height] of the window (standing for the monitor).
#   region            [x, y, width, height] of the pattern in the window: all of
#                     it, so each texel is one pixel (a multiple of 64 would show
#                     each texel as k x k pixels; the camera averages them).
#   settings.layout   windowed: borderless windows at `position` rather than a
#                     fullscreen window per physical monitor.
#   settings.verify   true: after every frame the window is read back from the X
#                     screen and must equal the pattern, or the show fails.
# camera              `driver: ptp-emulated`: the PTP/USB camera driver (drivers/ptp)
#                     over an emulated body on an emulated USB bus; `driver: ptp`
#                     is the same driver on real hardware (no `emulate` there).
#   iso, shutter,     exposure set over PTP when the camera opens (the emulated
#   aperture          camera's exposure is relative to ISO 100, 1/30 s, f/8).
#   emulate           the emulated body behind pyusb's backend interface; its
#                     keys define the virtual rig it sees:
#     scene           the object, a name from `rigctl simulate --list`.
#     resolution      camera pixels per side; must equal patterns.resolution
#                     (one camera pixel per texel).
#     spp             rays traced per camera pixel.
#     noise           read noise, linear units [0, 1]; drawn per photograph from
#                     what it shows, so a retaken or resumed frame is the same.
#     gamma           the sensor's response exponent; calibration linearises it.
#     image_format    png16: each capture is stored on the virtual card as a
#                     16-bit PNG (jpeg: 8-bit JPEG; tiff16: 16-bit TIFF).
# patterns            texture resolution (texels per side) of every pattern.
# button              `driver: virtual`: a virtual operator who confirms every
#                     prompt at once (placing or removing the object as asked).
# timing              short: nothing physical must settle, the operator is instant.
# stage               none: the virtual backdrop stays at one depth.
# extraction          one extraction process of two worker threads.
# storage.root        sessions are stored under ./sessions.

name: virtual-ptp
object: glass-sphere

monitors:
  - role: back
    driver: glfw
    position: [0, 0]
    resolution: [64, 64]
    region: [0, 0, 64, 64]
    settings:
      layout: windowed
      verify: true
  - role: left
    driver: glfw
    position: [80, 0]
    resolution: [64, 64]
    region: [0, 0, 64, 64]
    settings:
      layout: windowed
      verify: true
  - role: right
    driver: glfw
    position: [160, 0]
    resolution: [64, 64]
    region: [0, 0, 64, 64]
    settings:
      layout: windowed
      verify: true

camera:
  driver: ptp-emulated
  settings:
    iso: 100
    shutter: "1/30"
    aperture: 8.0
    emulate:
      scene: glass-sphere
      resolution: 64
      spp: 16
      noise: 0.002
      gamma: 2.2
      image_format: png16

patterns:
  resolution: 64

button:
  driver: virtual

timing:
  settle_s: 0.0
  capture_timeout_s: 10.0
  retries: 1
  prompt_timeout_s: 5.0

extraction:
  executor: process
  workers: 2

storage:
  root: sessions
