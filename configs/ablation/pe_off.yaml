# Table 5, play: no temporal position encoding (score weights kept).
model:
  memory:
    pe: none
