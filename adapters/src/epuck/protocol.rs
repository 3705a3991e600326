//! The E-puck2 Wi-Fi protocol, byte for byte (GCtronic's "Communication protocol: WiFi";
//! the robot's ESP32 firmware is the TCP server, port 1000).
//!
//! Computer to robot: one command packet of 21 bytes,
//!
//! | byte | field |
//! |---|---|
//! | 0 | `0x80` |
//! | 1 | request: bit 0 image stream, bit 1 sensor stream |
//! | 2 | settings: bit 0 calibrate IR, bit 1 obstacle avoidance off (always 0 here) |
//! | 3-4 | left wheel speed, int16 little-endian, steps/s |
//! | 5-6 | right wheel speed, int16 little-endian, steps/s |
//! | 7 | LEDs: bits 0-3 LED1/3/5/7, bit 4 body LED, bit 5 front LED |
//! | 8-19 | RGB LEDs 2, 4, 6, 8: red, green, blue, each 0-100 |
//! | 20 | sound (0 none) |
//!
//! Robot to computer, once it got a first command: packets that start with an id byte,
//! `0x01` + a 38 400-byte QQVGA RGB565 image, `0x02` + the 104-byte sensor block, `0x03`
//! alone (the answer to a command that requests neither). The sensor block follows the
//! advanced-sercom order of the e-puck 1.x: accelerometer (3 x i16), acceleration, orientation
//! and inclination (3 x f32), gyroscope (3 x i16), magnetometer (3 x f32), temperature (i8),
//! then the offsets [`SensorPacket`] reads: 8 proximity (u16) at 37, 8 ambient (u16) at 53,
//! time-of-flight distance (u16, mm) at 69, 4 microphones (u16) at 71, left and right step
//! counters (i16) at 79, battery (u16) at 83, micro-SD state at 85, TV remote (3 bytes) at 86,
//! selector at 89, 3 ground proximity (u16) at 90, 3 ground ambient (u16) at 96, button at
//! 102, one reserved byte. All little-endian.

/// Header of the command packet.
pub const COMMAND_ID: u8 = 0x80;
/// Size of the command packet, header included.
pub const COMMAND_SIZE: usize = 21;
/// Id of an image packet.
pub const IMAGE_ID: u8 = 0x01;
/// Id of a sensor packet.
pub const SENSORS_ID: u8 = 0x02;
/// Id of the empty acknowledgement.
pub const EMPTY_ID: u8 = 0x03;
/// Size of the sensor block after its id.
pub const SENSORS_SIZE: usize = 104;
/// Size of the image after its id (160 x 120 RGB565).
pub const IMAGE_SIZE: usize = 38_400;
/// Request bit: stream images.
pub const REQUEST_IMAGE: u8 = 0x01;
/// Request bit: stream sensors.
pub const REQUEST_SENSORS: u8 = 0x02;
/// The firmware clamps wheel speeds to this, steps/s.
pub const FIRMWARE_SPEED_LIMIT: i16 = 1100;

/// One command packet.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Command {
    /// [`REQUEST_IMAGE`] and [`REQUEST_SENSORS`] bits.
    pub request: u8,
    /// Settings bits (bit 0: calibrate the IR sensors).
    pub settings: u8,
    /// Wheel speeds in steps/s; [`Command::encode`] clamps them to the firmware's limit.
    pub left: i16,
    pub right: i16,
    /// LED bits.
    pub leds: u8,
    /// RGB LEDs 2, 4, 6, 8, each red, green, blue in 0-100.
    pub rgb: [[u8; 3]; 4],
    /// Sound id (0: none).
    pub sound: u8,
}

impl Command {
    /// A command that drives the wheels and streams sensors, everything else off.
    pub fn drive(left: i16, right: i16) -> Self {
        Self {
            request: REQUEST_SENSORS,
            left,
            right,
            ..Self::default()
        }
    }

    /// The 21 bytes on the wire.
    pub fn encode(&self) -> [u8; COMMAND_SIZE] {
        let limit = FIRMWARE_SPEED_LIMIT;
        let left = self.left.clamp(-limit, limit).to_le_bytes();
        let right = self.right.clamp(-limit, limit).to_le_bytes();
        let mut out = [0u8; COMMAND_SIZE];
        out[0] = COMMAND_ID;
        out[1] = self.request;
        out[2] = self.settings;
        out[3..5].copy_from_slice(&left);
        out[5..7].copy_from_slice(&right);
        out[7] = self.leds;
        for (k, led) in self.rgb.iter().enumerate() {
            for (c, value) in led.iter().enumerate() {
                out[8 + 3 * k + c] = (*value).min(100);
            }
        }
        out[20] = self.sound;
        out
    }

    /// Reads a command packet (the emulator's side). `None` unless `bytes` is one.
    pub fn decode(bytes: &[u8; COMMAND_SIZE]) -> Option<Self> {
        if bytes[0] != COMMAND_ID {
            return None;
        }
        let mut rgb = [[0u8; 3]; 4];
        for (k, led) in rgb.iter_mut().enumerate() {
            led.copy_from_slice(&bytes[8 + 3 * k..11 + 3 * k]);
        }
        Some(Self {
            request: bytes[1],
            settings: bytes[2],
            left: i16::from_le_bytes([bytes[3], bytes[4]]),
            right: i16::from_le_bytes([bytes[5], bytes[6]]),
            leds: bytes[7],
            rgb,
            sound: bytes[20],
        })
    }
}

/// The fields of a sensor block hcswarm reads.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SensorPacket {
    /// IR proximity 0 (nothing) to 4095 (touching), sensors 0-7 clockwise from front right.
    pub proximity: [u16; 8],
    /// IR ambient light 0 (bright) to 4095 (dark).
    pub ambient: [u16; 8],
    /// Time-of-flight distance ahead, mm.
    pub tof_mm: u16,
    /// Motor step counters, 1000 per wheel revolution.
    pub steps: [i16; 2],
    /// Battery voltage, raw ADC.
    pub battery: u16,
    /// Ground sensors: proximity 0 (no surface) to 1023 (white).
    pub ground: [u16; 3],
}

impl SensorPacket {
    /// Offsets in the 104-byte block.
    const PROXIMITY: usize = 37;
    const AMBIENT: usize = 53;
    const TOF: usize = 69;
    const STEPS: usize = 79;
    const BATTERY: usize = 83;
    const GROUND: usize = 90;

    /// Reads the 104 bytes after a [`SENSORS_ID`].
    pub fn decode(block: &[u8; SENSORS_SIZE]) -> Self {
        let u16_at = |offset: usize| u16::from_le_bytes([block[offset], block[offset + 1]]);
        let mut p = Self::default();
        for k in 0..8 {
            p.proximity[k] = u16_at(Self::PROXIMITY + 2 * k);
            p.ambient[k] = u16_at(Self::AMBIENT + 2 * k);
        }
        p.tof_mm = u16_at(Self::TOF);
        p.steps = [u16_at(Self::STEPS) as i16, u16_at(Self::STEPS + 2) as i16];
        p.battery = u16_at(Self::BATTERY);
        for k in 0..3 {
            p.ground[k] = u16_at(Self::GROUND + 2 * k);
        }
        p
    }

    /// Writes these fields into a 104-byte block, the rest zero (the emulator's side).
    pub fn encode(&self) -> [u8; SENSORS_SIZE] {
        let mut block = [0u8; SENSORS_SIZE];
        let mut put =
            |offset: usize, v: u16| block[offset..offset + 2].copy_from_slice(&v.to_le_bytes());
        for k in 0..8 {
            put(Self::PROXIMITY + 2 * k, self.proximity[k]);
            put(Self::AMBIENT + 2 * k, self.ambient[k]);
        }
        put(Self::TOF, self.tof_mm);
        put(Self::STEPS, self.steps[0] as u16);
        put(Self::STEPS + 2, self.steps[1] as u16);
        put(Self::BATTERY, self.battery);
        for k in 0..3 {
            put(Self::GROUND + 2 * k, self.ground[k]);
        }
        block
    }
}

/// A packet from the robot.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum RobotPacket {
    Sensors(SensorPacket),
    /// A QQVGA RGB565 image.
    Image(Vec<u8>),
    /// The acknowledgement of a command that requested nothing.
    Empty,
}

/// A byte that starts no packet the robot sends.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown packet id 0x{0:02x} from the robot")]
pub struct UnknownPacket(pub u8);

/// Splits the robot's byte stream into packets, whatever the TCP segments: feed it what the
/// socket returns, split or coalesced, and take the packets that are complete.
///
/// Packets are taken from a read offset; consumed bytes are shifted out only when they are
/// at least half the buffer, so a stream of many small packets costs linear time, not
/// quadratic.
#[derive(Clone, Debug, Default)]
pub struct PacketReader {
    buffer: Vec<u8>,
    /// Bytes of `buffer` already taken.
    start: usize,
}

impl PacketReader {
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends bytes read from the socket.
    pub fn feed(&mut self, bytes: &[u8]) {
        if self.start > 0 && self.start * 2 >= self.buffer.len() {
            self.buffer.drain(..self.start);
            self.start = 0;
        }
        self.buffer.extend_from_slice(bytes);
    }

    /// The next complete packet, if one is buffered. An unknown id is an error: the stream
    /// is out of step and the caller should drop the connection (the byte is consumed).
    pub fn next_packet(&mut self) -> Result<Option<RobotPacket>, UnknownPacket> {
        let rest = &self.buffer[self.start..];
        let Some(&id) = rest.first() else {
            return Ok(None);
        };
        let body = match id {
            SENSORS_ID => SENSORS_SIZE,
            IMAGE_ID => IMAGE_SIZE,
            EMPTY_ID => 0,
            other => {
                self.start += 1;
                return Err(UnknownPacket(other));
            }
        };
        if rest.len() < 1 + body {
            return Ok(None);
        }
        let packet = match id {
            SENSORS_ID => {
                let block: &[u8; SENSORS_SIZE] = rest[1..1 + SENSORS_SIZE]
                    .try_into()
                    .expect("length checked");
                RobotPacket::Sensors(SensorPacket::decode(block))
            }
            IMAGE_ID => RobotPacket::Image(rest[1..1 + IMAGE_SIZE].to_vec()),
            _ => RobotPacket::Empty,
        };
        self.start += 1 + body;
        Ok(Some(packet))
    }

    /// Bytes buffered but not yet a whole packet.
    pub fn pending(&self) -> usize {
        self.buffer.len() - self.start
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn command_packets_are_byte_exact() {
        let c = Command {
            request: REQUEST_SENSORS,
            settings: 0,
            left: 500,
            right: -300,
            leds: 0b0010_0001,
            rgb: [[100, 0, 0], [0, 100, 0], [0, 0, 100], [10, 20, 30]],
            sound: 0,
        };
        assert_eq!(
            c.encode(),
            [
                0x80, 0x02, 0x00, 0xF4, 0x01, 0xD4, 0xFE, 0x21, 100, 0, 0, 0, 100, 0, 0, 0, 100,
                10, 20, 30, 0x00
            ]
        );
        assert_eq!(Command::decode(&c.encode()), Some(c));
        // Speeds beyond the firmware's limit and colours beyond 100 are clamped.
        let wild = Command {
            left: i16::MAX,
            right: -2000,
            rgb: [[255; 3]; 4],
            ..Command::default()
        };
        let bytes = wild.encode();
        assert_eq!(i16::from_le_bytes([bytes[3], bytes[4]]), 1100);
        assert_eq!(i16::from_le_bytes([bytes[5], bytes[6]]), -1100);
        assert!(bytes[8..20].iter().all(|&b| b == 100));
        let mut not_a_command = bytes;
        not_a_command[0] = 0x81;
        assert_eq!(Command::decode(&not_a_command), None);
    }

    fn sensor_block() -> [u8; SENSORS_SIZE] {
        // Built from the firmware's layout by hand, not through `encode`.
        let mut b = [0u8; SENSORS_SIZE];
        for k in 0..8u16 {
            let prox = 100 * (k + 1);
            b[37 + 2 * k as usize..39 + 2 * k as usize].copy_from_slice(&prox.to_le_bytes());
            let amb = 4000 - k;
            b[53 + 2 * k as usize..55 + 2 * k as usize].copy_from_slice(&amb.to_le_bytes());
        }
        b[69..71].copy_from_slice(&321u16.to_le_bytes());
        b[79..81].copy_from_slice(&(-1234i16).to_le_bytes());
        b[81..83].copy_from_slice(&5678i16.to_le_bytes());
        b[83..85].copy_from_slice(&3900u16.to_le_bytes());
        b[90..92].copy_from_slice(&1000u16.to_le_bytes());
        b[92..94].copy_from_slice(&500u16.to_le_bytes());
        b[94..96].copy_from_slice(&10u16.to_le_bytes());
        // Fields hcswarm does not read, to be sure they do not leak in.
        b[36] = 25;
        b[71..79].fill(0xAB);
        b[96..104].fill(0xCD);
        b
    }

    #[test]
    fn sensor_blocks_decode_at_the_firmware_offsets() {
        let p = SensorPacket::decode(&sensor_block());
        assert_eq!(p.proximity, [100, 200, 300, 400, 500, 600, 700, 800]);
        assert_eq!(p.ambient, [4000, 3999, 3998, 3997, 3996, 3995, 3994, 3993]);
        assert_eq!(p.tof_mm, 321);
        assert_eq!(p.steps, [-1234, 5678]);
        assert_eq!(p.battery, 3900);
        assert_eq!(p.ground, [1000, 500, 10]);
        assert_eq!(SensorPacket::decode(&p.encode()), p);
    }

    #[test]
    fn split_and_coalesced_reads_give_whole_packets() {
        let mut stream = vec![SENSORS_ID];
        stream.extend_from_slice(&sensor_block());
        stream.push(EMPTY_ID);
        stream.push(IMAGE_ID);
        stream.extend((0..IMAGE_SIZE).map(|i| (i % 251) as u8));
        stream.push(SENSORS_ID);
        stream.extend_from_slice(&sensor_block());
        // Every way of cutting the stream in chunks of 1, 7, 105 and 4096 bytes.
        for chunk in [1, 7, 105, 4096, stream.len()] {
            let mut reader = PacketReader::new();
            let mut packets = Vec::new();
            for piece in stream.chunks(chunk) {
                reader.feed(piece);
                while let Some(p) = reader.next_packet().unwrap() {
                    packets.push(p);
                }
            }
            assert_eq!(packets.len(), 4, "chunk {chunk}");
            assert!(matches!(packets[0], RobotPacket::Sensors(s) if s.tof_mm == 321));
            assert_eq!(packets[1], RobotPacket::Empty);
            match &packets[2] {
                RobotPacket::Image(img) => {
                    assert_eq!(img.len(), IMAGE_SIZE);
                    assert_eq!(img[300], (300 % 251) as u8);
                }
                other => panic!("expected an image, got {other:?}"),
            }
            assert_eq!(reader.pending(), 0);
        }
    }

    #[test]
    fn a_long_run_of_small_packets_is_read_whole_and_leaves_nothing_behind() {
        // Two million acknowledgements in uneven chunks: every one is read, the buffer never
        // holds more than the unread part plus one chunk.
        let mut reader = PacketReader::new();
        let mut read = 0usize;
        let mut fed = 0usize;
        for chunk in [1usize, 4096, 65_536, 3].iter().cycle().take(120) {
            reader.feed(&vec![EMPTY_ID; *chunk]);
            fed += chunk;
            // Take all but one of them: the reader keeps an unread tail between feeds.
            while reader.pending() > 1 {
                assert_eq!(reader.next_packet(), Ok(Some(RobotPacket::Empty)));
                read += 1;
            }
            assert!(
                reader.buffer.len() <= 2 * (65_536 + 1),
                "{}",
                reader.buffer.len()
            );
        }
        while reader.next_packet() == Ok(Some(RobotPacket::Empty)) {
            read += 1;
        }
        assert_eq!(read, fed);
        assert_eq!(reader.pending(), 0);
    }

    #[test]
    fn unknown_headers_are_reported_and_skipped() {
        let mut reader = PacketReader::new();
        reader.feed(&[0x42, EMPTY_ID]);
        assert_eq!(reader.next_packet(), Err(UnknownPacket(0x42)));
        assert_eq!(reader.next_packet(), Ok(Some(RobotPacket::Empty)));
        assert_eq!(reader.next_packet(), Ok(None));
    }
}
