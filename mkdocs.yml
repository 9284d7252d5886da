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
  - API reference: api.md
  - Changelog: changelog.md
theme:
  name: mkdocs
plugins:
  - search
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
