site_name: rtls_eval
site_description: Evaluate and model the accuracy of real-time locating systems (UWB, camera vision)
docs_dir: docs
strict: true
nav:
  - Home: index.md
  - Architecture: architecture.md
  - results.json: results-json.md
  - Reproduction of the papers: reproduction.md
  - MQTT captures: mqtt.md
  - Files as they come: inputs.md
  - Vendor formats and ROS bags: vendors.md
  - Safety monitor: monitor.md
  - Digital twin: twin.md
  - Dask engine: dask.md
  - Notebooks:
      - Campaign walkthrough: notebooks/01-campaign-walkthrough.ipynb
      - LGV localizers: notebooks/02-lgv-localizers.ipynb
      - Digital twin: notebooks/03-digital-twin.ipynb
  - API reference: api.md
  - Changelog: changelog.md
theme:
  name: mkdocs
plugins:
  - search
  # the notebooks as they are stored, with the outputs the tests keep current
  # (tests/notebook_runs.py); not executed again by the docs build
  - mkdocs-jupyter:
      execute: false
      include_source: true
      include: ["*.ipynb"]
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            extensions:
              - docs/_ext/sphinx_roles.py:SphinxRoles
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
validation:
  links:
    not_found: warn
    absolute_links: info
    unrecognized_links: info
