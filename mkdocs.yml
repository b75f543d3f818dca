# The documentation site: ./dev docs builds it into site/ (open site/index.html; no server needed).
site_name: vbi_bayes
site_description: Bayesian system identification of bridges from the vibration of a vehicle that drives over them
docs_dir: docs
site_dir: site
strict: true
# Links end in .html, so the site works from the file system (file://).
use_directory_urls: false

# docs/ also holds data (studies, JSON results) and the build's own hook: not pages.
exclude_docs: |
  /hooks/
  *.nc
  *.nc.parts/
  *.json
# The study reports' tables are linked from the studies page, not listed in the nav.
not_in_nav: |
  /study/**/summary.md
  /study/**/table.md

validation:
  links:
    anchors: warn

theme:
  name: material
  font: false  # the system fonts: nothing is fetched when the site is opened
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

hooks:
  - docs/hooks/layout.py
  - docs/hooks/tables.py

plugins:
  - search
  - offline
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: false
            show_root_toc_entry: false
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: public

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

nav:
  - Home: index.md
  - Quick start: quickstart.md
  - Command line: cli.md
  - Python API: api.md
  - Model files: model-files.md
  - Dataset schema: dataset.md
  - Physics: model.md
  - Landscapes: landscapes.md
  - Likelihoods and noise models: likelihoods.md
  - Real sensors: sensors.md
  - Samplers: samplers.md
  - Model error: model-error.md
  - Several passes and damage: multipass.md
  - Noise studies: studies.md
  - Verification: verification.md
  - Benchmarks: benchmarks.md
  - Package layout: layout.md
  - API reference:
      - vbi_bayes.api: reference/api.md
      - vbi_bayes.config: reference/config.md
      - vbi_bayes.physics.vehicle: reference/physics_vehicle.md
      - vbi_bayes.physics.bridge: reference/physics_bridge.md
      - vbi_bayes.identify.inverse: reference/identify_inverse.md
      - vbi_bayes.samplers.base: reference/samplers_base.md
      - vbi_bayes.samplers.registry: reference/samplers_registry.md
      - vbi_bayes.noise.base: reference/noise_base.md
      - vbi_bayes.noise.registry: reference/noise_registry.md
      - vbi_bayes.likelihood.base: reference/likelihood_base.md
      - vbi_bayes.likelihood.registry: reference/likelihood_registry.md
      - vbi_bayes.priors: reference/priors.md
      - vbi_bayes.posterior.settings: reference/posterior_settings.md
      - vbi_bayes.posterior.adequacy: reference/posterior_adequacy.md
