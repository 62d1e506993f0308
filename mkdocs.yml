site_name: formation-sitl
site_description: A MAVLink SITL bridge for a distributed finite-time quadrotor formation controller
docs_dir: docs
site_dir: site
# No network at build or view time: no web fonts, nothing from a CDN, no plugin that fetches.
theme:
  name: material
  font: false
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    scheme: default
    primary: indigo
hooks:
  - docs/hooks/cli_reference.py  # writes reference/cli.md from bridge.cli.build_parser()
  - docs/hooks/results_tables.py  # renders docs/results/data/*.json into the Results pages
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences
validation:
  omitted_files: info  # results/ may keep pages reached from its index only
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
exclude_docs: |
  hooks/
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Guides:
      - Scenarios and generated swarms: guide/scenarios.md
      - The swarm as processes: guide/swarm-processes.md
      - Faults, the network model and campaigns: guide/faults-and-campaigns.md
      - Several machines and security: guide/several-machines.md
      - Disturbances: guide/disturbances.md
      - Missions: guide/missions.md
      - Monte Carlo studies and Dask clusters: guide/montecarlo.md
      - Your own controller, the Python API and the pytest plugin: guide/controller.md
  - Design:
      - Floors and subpackages: design/layers.md
      - Processes and their protocol: design/processes.md
      - The time model: design/time.md
      - The two loops of the reference simulator: design/two-loops.md
      - Frames, ids and ports: design/frames-ids-ports.md
      - The paper's equations in the code: design/equations.md
      - Faults and the network model: design/faults-network.md
      - Security: design/security.md
      - The Zenoh bus: design/zenoh.md
      - Departures from the paper: design/departures.md
  - Reference:
      - Command line: reference/cli.md
      - Scenario file: reference/scenario-file.md
      - Run directory: reference/run-directory.md
      - Python API: reference/api.md
      - PX4 surface: reference/px4-surface.md
  - Results:
      - Overview: results/index.md
      - Performance and scale: results/performance.md
      - The reference simulator's speed: results/engine.md
      - Robustness: results/robustness.md
      - Monte Carlo studies: results/montecarlo.md
      - Fidelity: results/fidelity.md
      - Security and faults: results/security-and-faults.md
