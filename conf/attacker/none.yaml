# No attack: the "adversary" is the expert itself.
defaults:
  - schema_none
