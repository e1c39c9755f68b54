# Table 4, QAM terms: confidence + similarity, no redundancy regulariser.
model:
  memory:
    redundancy: none
