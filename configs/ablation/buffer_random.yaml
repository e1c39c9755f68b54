# Table 2, memory buffer: K frames drawn at random (seeded by model.memory.options.random.seed).
model:
  memory:
    policy: random
