"""The acting side of HAVEN: world, env, policies, actors, rendering and the robot bridge.

Importing the package registers its Gymnasium envs (cheaply: no torch, no env module until `make`), so
`import actors; gymnasium.make("HavenNav-v0")` works, as does `gymnasium.make("actors:HavenNav-v0")`.
"""

import gymnasium as _gym

_gym.register(id="HavenNav-v0", entry_point="actors.env:HavenNavEnv")
_gym.register(id="HeadingNav-v0", entry_point="actors.heading_env:HeadingNavEnv")
