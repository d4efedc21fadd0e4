"""A short CliffWorld demo from the core: expert value, optimal value and a sampled return."""

import numpy as np

from advirl.data import sample_trajectories, trajectory_returns
from advirl.envs import cliffworld
from advirl.planning import policy_return, soft_value_iteration, value_iteration

mdp = cliffworld()
optimal = value_iteration(mdp)
expert = soft_value_iteration(mdp, alpha=1.0)
demos = sample_trajectories(mdp, expert.policy, 1000, np.random.default_rng(0))
returns = trajectory_returns(mdp, demos)
print(f"CliffWorld {mdp.grid.shape[1]}x{mdp.grid.shape[0]}, T={mdp.horizon}")
print(f"  optimal return (value iteration):     {policy_return(mdp, optimal.policy):8.3f}")
print(f"  expert return (soft VI, alpha=1):     {policy_return(mdp, expert.policy):8.3f}")
print(f"  sampled expert return (N=1000):       {returns.mean():8.3f} ± {returns.std(ddof=1) / np.sqrt(len(returns)):.3f}")
