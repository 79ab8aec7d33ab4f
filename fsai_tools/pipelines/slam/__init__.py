"""SLAM: EKF with NN / Mahalanobis NN / JCBB association, and MRPT's kf-slam."""

VARIANTS = ('ekf-nn', 'ekf-nn-maha', 'ekf-jcbb', 'mrpt-nn', 'mrpt-jcbb', 'recorded')
