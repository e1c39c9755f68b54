# Table 4, QAM terms: similarity only.
model:
  memory:
    options:
      ppm:
        use_confidence: false
        redundancy: none
