"""fsai-tools: offline dataset, perception and SLAM evaluation for Formula Student Driverless."""

__version__ = '0.1.0'
