# The adaptive QCLP of the defence studies: minimise return - 1 * causal entropy
# (the same as attacker=qclp attacker.entropy=1).
defaults:
  - qclp

entropy: 1
