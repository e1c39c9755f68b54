# Table 4, QAM terms: confidence + similarity, no redundancy regulariser.
model:
  memory:
    options:
      ppm:
        redundancy: none
