"""RekTNet cone keypoints: the network, its loss, crops from a dataset, training and inference."""
