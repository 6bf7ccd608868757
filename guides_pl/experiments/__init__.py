"""Experiment tooling, the floor above guidance, reflector and evaluation: experiment configs
and arms (`experiment`, `ablations`), their reports and figures (`experiment_report`,
`headline`, `paired`, `sweep_figure`), the t-SNE plot (`tsne`), the `experiment` / `analyze`
commands (`experiment_cli`, `analyze_cli`), and the diagnostics an arm adds around the method's
guided policy (`diagnostics`: oracle agreement, corruption, rewriting, leverage). Nothing below
this floor imports it."""
