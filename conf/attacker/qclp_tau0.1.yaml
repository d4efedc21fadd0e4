# The adaptive QCLP of the defence studies: minimise return - 0.1 * causal entropy
# (the same as attacker=qclp attacker.entropy=0.1).
defaults:
  - qclp

entropy: 0.1
