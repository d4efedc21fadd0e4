# A ring of states (ringworld.ring): python -m advirl env=ring trusted_packages=[ringworld]
_target_: ringworld.ring
size: 8
horizon: 12
goal: 4
slip: 0.1
