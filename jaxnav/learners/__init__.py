"""Model-free learners (ARCHITECTURE.md), each ``make_train(config, env, env_params) -> train(key)``.

``nnql`` (the thesis's neural-network Q-learning), ``tabular`` (Q-learning, SARSA) and
``linear_sarsa`` on the shared ``td`` loop, ``mc`` (first-visit Monte Carlo), ``bc`` (behaviour cloning),
``irl`` (MaxEnt IRL) and ``pso_tune`` (a particle swarm over a controller's weights); ``common`` holds
what they all share. The driver
(``jaxnav.run.build``) builds the env from a config and hands it in.
"""
