# Table 4, pick/play: neither (all frames, plain read-out).
model:
  memory:
    options:
      ppm:
        pick: false
    play: false
