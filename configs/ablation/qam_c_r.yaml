# Table 4, QAM terms: confidence + redundancy (S = S^c + R), no similarity.
model:
  memory:
    options:
      ppm:
        similarity: none
