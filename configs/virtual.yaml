# The virtual rig: the embedded default profile (rigd.profile.default_profile()).
#
# No hardware: every device is simulated by drivers/virtual, so a whole capture
# session runs on any machine (CI, a laptop). `rigctl profile schema` prints the
# schema of every key; the virtual drivers read the settings below.
#
# object              what is photographed, naming each session that does not
#                     name its own (`rigctl start-session --object`).
# monitors            the faces, backdrop first. `driver: virtual` is a simulated
#                     monitor; `role` names the face the ray tracer renders
#                     (back = backdrop behind the object, left/right = sidedrops).
#   resolution        [width, height] of the monitor: a lab monitor's 1920x1200
#   region            with its 1024x1024 pattern region, scaled by 1/8, so each
#                     texel is one monitor pixel; the frame code (each frame's
#                     number, checked in every photograph) is drawn in the margin
#                     below the region (extraction/frame_code.py).
# camera              `driver: virtual`: the ray-traced camera of the virtual rig.
#   camera_model      realistic: a camera that sees the rig as a real one does,
#                     14 degrees off axis through a distorting lens, the backdrop a
#                     tilted, slightly bulging quadrilateral with the dark room
#                     around it; vignetting, a filmic response, cross-talk, shot
#                     and read noise; each monitor with its own gamma, black and
#                     primaries (drivers/virtual/realism.py, PRESETS["realistic"]).
#                     Its photographs are registered to the backdrop from the
#                     reference Gray codes before extraction (session frame
#                     "camera"). `texture` is the camera that frames the backdrop
#                     texel for texel (one pixel per texel, no registration).
#   imperfections     overrides of the preset, e.g. {camera: {k1: 0}}.
#   scene             the object in the rig, a name from `rigctl simulate --list`.
#   resolution        [width, height] of the camera's photographs.
#   texture_resolution  monitor texels per side: patterns.resolution.
#   spp               rays traced per camera pixel (anti-aliasing, roughness).
#   trigger_s         simulated latencies in seconds, slept by the driver so that
#   exposure_s        the capture engine's overlap of download and display is
#   download_s        exercised without slowing the tests.
# patterns            texture resolution (texels per side) of every pattern;
#                     levels 0 = Gray-code down to one texel.
# button              `driver: virtual`: a virtual operator who confirms every
#                     prompt at once (placing or removing the object as asked).
# timing              short: nothing physical must settle, the operator is instant.
# stage               none: the virtual backdrop stays at one depth.
# extraction          one extraction process of two worker threads.
# storage.root        sessions are stored under ./sessions.

name: virtual
object: glass-sphere

monitors:
  - role: back
    driver: virtual
    resolution: [240, 150]
    region: [56, 11, 128, 128]
  - role: left
    driver: virtual
    resolution: [240, 150]
    region: [56, 11, 128, 128]
  - role: right
    driver: virtual
    resolution: [240, 150]
    region: [56, 11, 128, 128]

camera:
  driver: virtual
  settings:
    camera_model: realistic
    scene: glass-sphere
    resolution: [288, 216]
    texture_resolution: 128
    spp: 4
    trigger_s: 0.0
    exposure_s: 0.01
    download_s: 0.01

patterns:
  resolution: 128

button:
  driver: virtual

timing:
  settle_s: 0.0
  capture_timeout_s: 5.0
  retries: 1
  prompt_timeout_s: 5.0

extraction:
  executor: process
  workers: 2

storage:
  root: sessions
