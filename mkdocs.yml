site_name: sb3-hlsl
site_description: Hierarchical Latent Space Learning (HLSL) for Stable-Baselines3
docs_dir: docs
site_dir: site
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Algorithm: algorithm.md
  - API: api.md
  - Your own env: envs.md
  - Scaling out (several seeds, Ray): scaling-out.md
  - Deviations from the reference: deviations.md
  - Downstream (agents, planner): downstream.md
  - Upper levels (the seed lottery): upper-levels.md
  - Benchmarks: benchmarks.md
  - FAQ: faq.md
theme:
  name: readthedocs
markdown_extensions:
  - tables
  - toc:
      permalink: true
