site_name: pinn_jax
site_description: Model predictive control of process systems with physics-informed neural networks, in JAX
docs_dir: docs
site_dir: build/site
theme:
  name: readthedocs
  navigation_depth: 3
strict: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code
  - admonition
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: false
            show_root_toc_entry: false
            show_submodules: false
            members_order: source
            heading_level: 2
            show_signature_annotations: true
            separate_signature: true
            filters: ["!^_"]
nav:
  - Home: index.md
  - Getting started: getting_started.md
  - Command lines and configuration: usage.md
  - "Tutorial: your own plant": your_own_plant.md
  - Numerics and defaults: numerics.md
  - Limits and failure behaviour: limits.md
  - On the plant: plant.md
  - Results:
      - results/index.md
      - PINN accuracy: results/accuracy.md
      - Closed loops: results/closed_loop.md
      - State limits and rti: results/mpc_study.md
      - Speed: results/speed.md
      - Outside JAX: results/export.md
      - Estimation: results/estimation.md
      - Reliability and batched throughput: results/scenarios.md
      - Tuning: results/tuning.md
      - Plant-model mismatch: results/mismatch.md
      - Error bounds and the guarded MPC: results/stress.md
      - On the plant network: results/plant.md
  - Training ablations: ablations.md
  - API reference:
      - api/index.md
      - pinn_jax.systems: api/systems.md
      - pinn_jax.reference: api/reference.md
      - pinn_jax.nets: api/nets.md
      - pinn_jax.residuals: api/residuals.md
      - pinn_jax.ntk: api/ntk.md
      - pinn_jax.sparsity: api/sparsity.md
      - pinn_jax.training: api/training.md
      - pinn_jax.data: api/data.md
      - pinn_jax.model: api/model.md
      - pinn_jax.certify: api/certify.md
      - pinn_jax.evaluate: api/evaluate.md
      - pinn_jax.mpc: api/mpc.md
      - pinn_jax.closed_loop: api/closed_loop.md
      - pinn_jax.scenarios: api/scenarios.md
      - pinn_jax.estimation: api/estimation.md
      - pinn_jax.tune: api/tune.md
      - pinn_jax.casadi_nmpc: api/casadi_nmpc.md
      - pinn_jax.export: api/export.md
      - pinn_jax.symbolic: api/symbolic.md
      - pinn_jax.plots: api/plots.md
      - pinn_jax.runtime: api/runtime.md
      - pinn_jax.io: api/io.md
