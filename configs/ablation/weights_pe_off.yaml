# Table 5, play: neither score weights nor temporal PE.
model:
  memory:
    weights: none
    pe: none
