# Table 4, QAM terms: similarity with redundancy, no confidence.
model:
  memory:
    options:
      ppm:
        use_confidence: false
