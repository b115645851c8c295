# The reference of skycast, built by `make docs` (mkdocs build --strict, part of `make test`).
# Built-in theme, no highlight.js from a CDN (code is coloured by Pygments at build time):
# the build and the built site need no network.
site_name: skycast
site_description: Trajectory and NOMA power planning for a multicasting UAV, served over HTTP and flown over MAVLink
docs_dir: docs
site_dir: site
use_directory_urls: false
strict: true

theme:
  name: mkdocs
  highlightjs: false
  navigation_depth: 3

extra_css:
  - css/pygments.css

nav:
  - Overview: index.md
  - Getting started: getting-started.md
  - Dashboard: dashboard.md
  - HTTP service: http.md
  - Position feeds and wall clocks: feeds.md
  - Fleet sessions: fleet-sessions.md
  - Command line: cli.md
  - Request and result: request.md
  - Methods: methods.md
  - Fleets: fleet.md
  - Airspace: airspace.md
  - Reproducing the paper: reproduce.md
  - Missions and geofence: missions.md
  - Live flight: flight.md
  - Benchmarks and kernels: benchmarks.md
  - Architecture and deploy: architecture.md
  - API:
      - planner: api/planner.md
      - mavlink_bridge: api/mavlink_bridge.md
      - service: api/service.md

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - toc:
      permalink: true
  - tables
  - admonition
  - pymdownx.highlight:
      use_pygments: true
  - pymdownx.superfences

exclude_docs: |
  hooks.py

hooks:
  - docs/hooks.py

plugins:
  - search
  - autorefs
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_submodules: false
            members_order: source
            filters: ["!^_"]
            heading_level: 2
