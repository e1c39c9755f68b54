# Table 4, QAM terms: confidence S^c only.
model:
  memory:
    options:
      ppm:
        similarity: none
        redundancy: none
