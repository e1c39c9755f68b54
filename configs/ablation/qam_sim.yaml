# Table 4, QAM terms: similarity only.
model:
  memory:
    use_confidence: false
    redundancy: none
