"""The RL domain: tasks and their reward components (`tasks`), the proxy reward R(theta)
(`rewards`), the objectives a trained policy is judged by (`objectives`), the study
configuration model (`spec`) and how studies are built from it (`studies`).

The CLI, the experiment runner and the worker share these. None imports torch, and only
`rewards` (the gymnasium wrapper) imports gymnasium, so `autorl study create` and `autorl run`
need neither; the worker's process (lease loop, outbox, training, evaluation) stays in
`autorl.worker`."""
