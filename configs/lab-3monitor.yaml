# The lab rig: a backdrop and two sidedrops, a PTP camera over USB, a GRBL
# linear stage under the backdrop and a USB foot pedal.
#
# `rigctl profile check configs/lab-3monitor.yaml` validates it on any machine:
# no device is opened until a session starts. `rigctl profile schema` documents
# every key.
#
# monitors     backdrop first. `match` picks the physical monitor by (a substring
#              of) its name as GLFW reports it: on X11 the connector (DP-1,
#              HDMI-0; `xrandr --listmonitors` shows them); `position` is the
#              fallback when names are ambiguous or change.
#   region     [x, y, width, height] of the pattern within the monitor: a
#              centred 1024x1024 square of the 1920x1200 mode, so a 512-texel
#              pattern shows each texel as 2x2 pixels.
# camera       settings applied before every session: ISO, shutter (a fraction
#              as a string), aperture (f-number); vendor_id/product_id pick the
#              camera when several are attached (optional).
# stage        depths_mm: the backdrop positions captured, in millimetres from home:
#              near and far (and a third between), joined into a depth-corrected
#              matte; connection (orientation, third-depth, straight, flipped)
#              says how each pixel's two rectangles are joined.
# button       a USB HID foot pedal: its ids and which bit of which report byte
#              is the press.
# capture      check_alignment: each backdrop photograph of the object is compared
#              with its reference and taken again where a knocked camera or
#              monitor shows; false for an object that shifts the backdrop
#              without dimming it (a coated, tilted plate). The frame code is
#              read either way.

name: lab-3monitor

monitors:
  - role: back
    driver: glfw
    match: "DP-2"
    position: [1920, 0]
    resolution: [1920, 1200]
    region: [448, 88, 1024, 1024]
  - role: left
    driver: glfw
    match: "DP-1"
    position: [0, 0]
    resolution: [1920, 1200]
    region: [448, 88, 1024, 1024]
  - role: right
    driver: glfw
    match: "DP-3"
    position: [3840, 0]
    resolution: [1920, 1200]
    region: [448, 88, 1024, 1024]

camera:
  driver: ptp
  settings:
    iso: 100
    shutter: "1/30"
    aperture: 8.0
    # vendor_id: 0x04a9   # optional: which camera, when several are attached
    # product_id: 0x32d9

patterns:
  resolution: 512

stage:
  driver: grbl
  settings:
    port: /dev/ttyUSB0
    baud: 115200
    min_mm: 0      # soft limits: the travel the backdrop may use
    max_mm: 250
  depths_mm: [0, 40]

button:
  driver: hid
  settings:
    vendor_id: 0x0c45
    product_id: 0x7403
    report_size: 8   # bytes per input report
    byte: 2          # the byte holding the pedal state
    mask: 0x01       # the bit that is set while pressed

timing:
  settle_s: 0.2
  capture_timeout_s: 10.0
  retries: 2
  prompt_timeout_s: 3600.0

capture:
  check_alignment: true

extraction:
  executor: process
  workers: 2

storage:
  root: /srv/envmatte/sessions
