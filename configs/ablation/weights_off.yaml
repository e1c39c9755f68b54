# Table 5, play: no score weights on the keys (temporal PE kept).
model:
  memory:
    weights: none
