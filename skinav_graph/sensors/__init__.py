"""Layer 2, what the sensors are: named error profiles in datasheet units (:mod:`.profiles`) and the ``sensors:``
settings that override them (:mod:`.settings`), the IMU's sample timing (:mod:`.imu_timing`), range saturation
(:mod:`.saturation`) and the screening of gross GNSS fixes (:mod:`.screening`).
"""
