"""The STM32 gimbal: wire protocol, serial transport, clock sync and dynamics."""
