"""Training side: NVFormer and the LSTM/Transformer baselines, data sets, training,
evaluation (Table I) and ONNX export; ``artifacts/`` holds the shipped models. The only
package that imports torch.

May import ``gateway`` (feature definitions, the ONNX predictor); ``replay`` only inside
functions that need it (building training data from the virtual fleet), never at import.
"""
