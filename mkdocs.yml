site_name: sva-gym
site_description: "Search, Value, Act: MCTS-distilled best-of-N action selection for frozen policies in Gymnasium"
docs_dir: docs
# the hook is build machinery, not a page
exclude_docs: |
  _hooks/
hooks:
  - docs/_hooks/doctest_blocks.py

nav:
  - Home: index.md
  - Install: install.md
  - The three stages:
      - Search: search.md
      - Value: value.md
      - Transformer Q-model: transformer.md
      - Act: act.md
  - "Pixels: camera observations": pixels.md
  - Bring your own env: envs.md
  - Bring your own policy: policies.md
  - Command line: cli.md
  - File formats: formats.md
  - Evaluation and benchmarks: evaluation.md
  - The paper's method: paper.md
  - Troubleshooting: troubleshooting.md
  - API reference:
      - sva_gym: api/index.md
      - Simulator: api/sim.md
      - Search: api/search.md
      - Data: api/data.md
      - Value: api/value.md
      - Act: api/act.md
      - Policies and protocols: api/policies.md
      - Evaluate: api/evaluate.md

theme:
  name: material
  features:
    - content.code.copy
    - navigation.sections
    - navigation.top

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            merge_init_into_class: true
            show_if_no_docstring: false
            filters: ["!^_"]

validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    # The pages link to files outside docs/ (BENCHMARKS.md, examples/, CHANGELOG.md) that
    # mkdocs does not copy; tests/test_docs.py checks every relative link, in and out of
    # docs/, against the files on disk instead.
    not_found: info
    anchors: warn
    unrecognized_links: info
