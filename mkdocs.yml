# The documentation site: `mkdocs build --strict` (tests/test_docs.py builds it with warnings as errors)
site_name: tiltfusion
site_description: Tilt angle, tilt rate and gyro drift by Kalman fusion of an inclinometer or accelerometer with a rate gyro
docs_dir: docs
validation:
  links: {not_found: warn, anchors: warn, unrecognized_links: warn}
site_dir: site
strict: true
theme:
  name: material
  features: [navigation.sections, content.code.copy]
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.arithmatex
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: null
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
nav:
  - Home: index.md
  - User guide:
      - Models and decisions: model.md
      - Logs in, estimates out: logs.md
      - Calibration and tuning: tuning.md
      - 6-axis IMUs and 3-D tilt: imu.md
      - Live streaming: stream.md
      - C export: export-c.md
      - The balancing robot: robot.md
      - Reliability: reliability.md
  - API reference: api.md
