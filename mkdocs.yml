site_name: mixioc
site_description: Inverse optimal control from demonstrations of mixed quality (IOCfDMQ), in JAX.
docs_dir: docs
site_dir: site
strict: true
not_in_nav: |
  figures/*.md
  figures/*/*.md
exclude_docs: |
  results/data/
nav:
  - Home: index.md
  - Getting started:
      - Your own system: own-system.md
      - Your own gymnasium environment: own-environment.md
  - The guide: guide.md
  - Architecture: architecture.md
  - API reference:
      - Fitting: api/fitting.md
      - Methods: api/methods.md
      - Systems and dynamics: api/systems.md
      - Demonstrations and files: api/data.md
      - Fitted models: api/models.md
      - Tasks: api/tasks.md
      - Experiments: api/experiments.md
  - Results:
      - The claims: claims.md
      - The pendulum (Fig. 1): results/pendulum.md
      - MuJoCo with learned dynamics (Fig. 2): results/mujoco.md
      - The model-free ladder: results/ladder.md
      - Range readings and images: results/observations.md
      - Mixed data as a user records it: results/user-mixes.md
      - The field's protocols: results/field.md
      - What each result cost: performance.md
      - The journal (history): journal/RESULTS.md
  - File formats: DATA_FORMAT.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: google
            docstring_options:
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: false
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
