# Table 4, pick/play: no top-K selection (attend to all frames), play still on.
model:
  memory:
    options:
      ppm:
        pick: false
