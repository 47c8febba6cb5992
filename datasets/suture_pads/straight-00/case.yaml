schema_version: 1
kind: suture
generator:
  name: isur.sutureplan.synthetic
  version: 0.1.0
  git: dfbea6b-dirty
images:
  left: left.jpg
  right: right.jpg
calibration: calib.json
settings:
  spacing_mm: 5.0
  bite_mm: 5.0
  start: auto
  depth_range_mm:
  - 100.0
  - 700.0
