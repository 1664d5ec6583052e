site_name: jaxshade
site_description: A differentiable shader executor in JAX — Minko-style shader graphs, a jit rasterizer, and fitting.
repo_name: jaxshade
docs_dir: docs
site_dir: site
strict: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      primary: deep purple
      toggle: {icon: material/brightness-7, name: Dark mode}
    - scheme: slate
      primary: deep purple
      toggle: {icon: material/brightness-4, name: Light mode}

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
            docstring_style: null
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: false
            members_order: source
            show_if_no_docstring: false
            filters: ["!^_"]
            heading_level: 2

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc: {permalink: true}
  - pymdownx.highlight: {anchor_linenums: true}
  - pymdownx.superfences
  - pymdownx.details

nav:
  - Getting started: index.md
  - Guide:
      - The shader language: language.md
      - Effects gallery: effects.md
      - Rendering conventions: conventions.md
      - Differentiability: differentiability.md
      - Fitting: fitting.md
      - Passes and render states: passes.md
      - Scale-out over devices and hosts: scale-out.md
      - Shader files: shader-files.md
      - GLSL export and share pages: glsl.md
      - The ShaderLab (jaxshade lab): lab.md
      - Command line: cli.md
      - Benchmarks: benchmarks.md
      - The test suite: testing.md
  - API reference:
      - Rendering: api/rendering.md
      - Meshes and cameras: api/scene.md
      - Rasterizer primitives: api/rasterizer.md
      - Images and textures: api/images.md
      - Shaders as data: api/shader-data.md
      - Errors: api/errors.md
      - Effects: api/effects.md
      - Fitting: api/fit.md
      - ShaderLab: api/lab.md
