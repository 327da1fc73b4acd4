/**:
  ros__parameters:
    encoder_counts: 16384
