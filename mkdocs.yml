# The documentation site: the Markdown of docs/ and an API reference built from the
# docstrings (mkdocstrings).  pip install -e '.[docs]'; mkdocs build --strict (tests/test_docs_site.py)
site_name: pendulum-twin
site_description: A digital twin of the Lab-1 cart-pendulum rig
docs_dir: docs
site_dir: site
strict: true
theme:
  name: mkdocs
nav:
  - Home: index.md
  - Using the twin:
      - The interactive twin (play): play.md
      - The Lab-1 API: lab1.md
      - Control: control.md
      - Gymnasium environments: envs.md
      - Other tools (pandas, python-control, SB3): tools.md
      - Sweeps: sweeps.md
  - The rig:
      - The live twin: live.md
      - The remote lab (serve): remote-lab.md
      - Our rig firmware: firmware.md
      - Recordings: recordings.md
      - Calibration: calibration.md
      - Model card (the rig preset): model-card.md
  - The model:
      - The physics (MODEL.md): model.md
      - The engine: physics.md
      - Validation: validation.md
      - Bad input and faults: faults.md
      - Architecture: architecture.md
  - API reference: api.md
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
