"""Experiment tooling, the floor above guidance, reflector and evaluation: experiment configs
and arms (`experiment`, `ablations`), their reports and figures (`experiment_report`,
`headline`, `paired`, `sweep_figure`), the t-SNE plot (`tsne`) and the `experiment` / `analyze`
commands (`experiment_cli`, `analyze_cli`). Nothing below this floor imports it."""
