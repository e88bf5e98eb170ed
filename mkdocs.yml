# The documentation site: `make docs` builds it strict (any warning fails: a broken link or
# anchor, a page in the nav that does not exist, a page that is in no nav).
# The reference and results pages are generated at build time by tools/docgen/hooks.py
# from the code and from the benchmarks' JSON in docs/results/data/.
site_name: ehss-rt
site_description: A real-time position controller service for electro-hydraulic servo axes
docs_dir: docs
site_dir: out/site
strict: true
use_directory_urls: false

theme:
  name: material
  font: false            # no web fonts: the site reads offline, on a rig network
  features:
    - navigation.sections
    - navigation.indexes
    - toc.follow
    - content.code.copy

hooks:
  - tools/docgen/hooks.py

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.snippets:      # deploy.md includes deploy/README.md's install steps
      base_path: ["."]
      check_paths: true

nav:
  - Home: index.md
  - Getting started:
      - Install: install.md
      - First run: first-run.md
  - Operating:
      - The host app and its exit codes: host-app.md
      - The service, its states and faults: service.md
      - The operator console: console.md
      - Recordings and the fault black box: recordings.md
      - Offline studies: studies.md
      - "Robust control: options, feasibility, capacity": robust-control.md
  - Rigs:
      - CAN: can.md
      - CANopen: canopen.md
      - CANopen on a real rig: canopen-rig.md
      - Commissioning: commissioning.md
  - Deploying:
      - Deploying with systemd: deploy.md
      - Real-time tuning: realtime.md
      - Troubleshooting: troubleshooting.md
  - Contributing:
      - Architecture: architecture.md
      - Testing: testing.md
      - Benchmarks: benchmarks.md
  - Reference:
      - Configuration keys: reference/config.md
      - Command line: reference/cli.md
      - Host link tables: reference/host-link.md
      - Host link protocol: protocol.md
  - Results:
      - results/index.md
      - "The paper's tables, re-run": results/compare.md
      - Robustness: results/robustness.md
      - "Commissioned vs family-robust": results/commissioned.md
      - The 1 kHz loop: results/loop.md
      - CAN: results/can.md
      - CANopen: results/canopen.md
      - Fuzzing: results/fuzz.md
      - Fault matrix: results/faults.md
      - Soak: results/soak.md
      - Identification: results/identification.md
      - Carried over: results/carried-over.md
  - "Paper comparison: every deviation": paper-notes.md
