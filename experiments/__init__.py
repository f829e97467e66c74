"""rostrack experiments: run configs, the paper's evaluation protocol, figures and the ``rostrack`` CLI.

Modules (import the ones you need; nothing heavy is imported here, so ``rostrack --help`` is fast):

- ``config``: TOML run configs, strict validation, ``--set section.key=value`` overrides.
- ``metrics``: IQM, stratified bootstrap CIs, probability of improvement (Agarwal et al. 2021).
- ``evaluation``: the paper's protocol (section V-D): paired episodes, per-step errors, summaries.
- ``policies``: resolve a baseline name, a run folder or a checkpoint into a policy.
- ``training``: the one module that talks to ``algorithms/`` (train, load, save).
- ``studies``: the loop-radius study (paper Fig. 5).
- ``plots``: the five figures (Agg backend, PNG and SVG).
- ``reporting``: markdown tables and reports.
- ``render``: GIF/MP4 from ``rgb_array`` frames.
- ``sweep``, ``bench``, ``reproduce``: the corresponding subcommands.
- ``cli``: ``rostrack`` (``main(argv)``).
"""
