# Table 4, QAM terms: confidence S^c only.
model:
  memory:
    similarity: none
    redundancy: none
