//! A small ASAM MDF 4.10 writer: the subset `bench log --format mf4` needs.
//!
//! File layout (every block 8-byte aligned, little endian):
//!
//! ```text
//! ID  file identification, "MDF     4.10"
//! HD  header: start time (wall clock of the first sample), first DG, FH
//! FH  file history (mandatory in 4.x)
//! DG1 telemetry: CG (no record id) -> CN t_s (time master), seq, wall_ns, one CN per SIGNALS
//!     entry, each with a TX name, a TX unit and a TX comment; DT with the records
//! DG2 CAN bus logging (ASAM MDF bus-logging): CG flagged bus event, acquisition name
//!     "CAN_DataFrame", SI source of bus type CAN; CN Timestamp (time master) and CN
//!     CAN_DataFrame (byte array) composed of CAN_DataFrame.BusChannel, .ID, .IDE, .DLC,
//!     .DataLength, .DataBytes, .Dir, .FaultInjected; DT with the records
//! ```
//!
//! Telemetry records stream straight to the file; CAN records are held in memory (26 bytes a
//! frame) and written at [`Mdf4Writer::finish`], which then patches the DT lengths and the
//! cycle counts. A file that was not finished (the process was killed) is not valid.

use std::io::{self, Seek, SeekFrom, Write};

use super::samples::{can_flags, CanSample};
use super::signals::{TelemetrySample, SIGNALS};

const DT_UINT_LE: u8 = 0;
const DT_FLOAT_LE: u8 = 4;
const DT_BYTE_ARRAY: u8 = 10;
const CN_FIXED: u8 = 0;
const CN_MASTER: u8 = 2;
const SYNC_NONE: u8 = 0;
const SYNC_TIME: u8 = 1;
const CG_FLAG_BUS_EVENT: u16 = 0x02;
const CG_FLAG_PLAIN_BUS_EVENT: u16 = 0x04;
const SI_TYPE_BUS: u8 = 2;
const SI_BUS_CAN: u8 = 2;
const SI_FLAG_SIMULATED: u8 = 1;

/// Bytes of one CAN record: Timestamp f64, then the 18-byte CAN_DataFrame.
const CAN_RECORD_BYTES: u32 = 26;

/// Blocks built in memory before they go to the file; links are patched by address.
struct Blocks {
    buf: Vec<u8>,
}

impl Blocks {
    fn new() -> Self {
        Blocks { buf: Vec::new() }
    }

    fn pad(&mut self) {
        while !self.buf.len().is_multiple_of(8) {
            self.buf.push(0);
        }
    }

    /// Appends a block with `links` zero links and `data`; returns its address.
    fn block(&mut self, id: &[u8; 2], links: usize, data: &[u8]) -> u64 {
        self.pad();
        let addr = self.buf.len() as u64;
        let len = 24 + 8 * links as u64 + data.len() as u64;
        self.buf.extend_from_slice(b"##");
        self.buf.extend_from_slice(id);
        self.buf.extend_from_slice(&[0; 4]);
        self.buf.extend_from_slice(&len.to_le_bytes());
        self.buf.extend_from_slice(&(links as u64).to_le_bytes());
        self.buf.resize(self.buf.len() + 8 * links, 0);
        self.buf.extend_from_slice(data);
        addr
    }

    fn link(&mut self, block: u64, index: usize, target: u64) {
        let at = block as usize + 24 + 8 * index;
        self.buf[at..at + 8].copy_from_slice(&target.to_le_bytes());
    }

    fn tx(&mut self, text: &str) -> u64 {
        let mut data = text.as_bytes().to_vec();
        data.push(0);
        while !data.len().is_multiple_of(8) {
            data.push(0);
        }
        self.block(b"TX", 0, &data)
    }
}

/// One channel to describe.
struct Cn<'a> {
    name: &'a str,
    unit: &'a str,
    comment: &'a str,
    cn_type: u8,
    sync: u8,
    data_type: u8,
    byte_offset: u32,
    bit_count: u32,
}

/// Appends a CN with its TX blocks; returns its address.
fn channel(b: &mut Blocks, cn: &Cn<'_>) -> u64 {
    let mut data = Vec::with_capacity(72);
    data.extend_from_slice(&[cn.cn_type, cn.sync, cn.data_type, 0]);
    data.extend_from_slice(&cn.byte_offset.to_le_bytes());
    data.extend_from_slice(&cn.bit_count.to_le_bytes());
    data.extend_from_slice(&0u32.to_le_bytes()); // flags
    data.extend_from_slice(&0u32.to_le_bytes()); // invalidation bit
    data.extend_from_slice(&[0, 0]); // precision, reserved
    data.extend_from_slice(&0u16.to_le_bytes()); // attachments
    data.resize(72, 0); // value range, limits, extended limits: unused
    let addr = b.block(b"CN", 8, &data);
    let name = b.tx(cn.name);
    b.link(addr, 2, name);
    if !cn.unit.is_empty() {
        let unit = b.tx(cn.unit);
        b.link(addr, 6, unit);
    }
    if !cn.comment.is_empty() {
        let comment = b.tx(cn.comment);
        b.link(addr, 7, comment);
    }
    addr
}

/// Links a list of CNs through `cn_cn_next`; returns the first.
fn chain(b: &mut Blocks, cns: &[u64]) -> u64 {
    for w in cns.windows(2) {
        b.link(w[0], 0, w[1]);
    }
    cns.first().copied().unwrap_or(0)
}

fn cg_data(record_bytes: u32, flags: u16, path_separator: u16) -> Vec<u8> {
    let mut data = Vec::with_capacity(32);
    data.extend_from_slice(&0u64.to_le_bytes()); // record id
    data.extend_from_slice(&0u64.to_le_bytes()); // cycle count, patched at the end
    data.extend_from_slice(&flags.to_le_bytes());
    data.extend_from_slice(&path_separator.to_le_bytes());
    data.extend_from_slice(&[0; 4]);
    data.extend_from_slice(&record_bytes.to_le_bytes());
    data.extend_from_slice(&0u32.to_le_bytes()); // invalidation bytes
    data
}

/// Bytes of one telemetry record: seq, wall_ns, t_s and every signal, 8 bytes each.
pub fn telemetry_record_bytes() -> u32 {
    8 * (3 + SIGNALS.len() as u32)
}

/// Writes an MDF 4.10 file of telemetry samples and CAN frames. See the module docs.
pub struct Mdf4Writer<W: Write + Seek> {
    out: W,
    tel_cg: u64,
    tel_dt: u64,
    can_dg: u64,
    can_cg: u64,
    tel_count: u64,
    can_count: u64,
    can_records: Vec<u8>,
    record: Vec<u8>,
}

/// Offset of `cg_cycle_count` in a CG block (header 24 + 6 links + record id 8).
const CG_CYCLE_COUNT_AT: u64 = 24 + 6 * 8 + 8;

impl<W: Write + Seek> Mdf4Writer<W> {
    /// Writes the metadata blocks; `start_wall_ns` (ns since the Unix epoch) is the time of
    /// sim time 0.
    pub fn new(mut out: W, start_wall_ns: u64) -> io::Result<Self> {
        let mut b = Blocks::new();
        // ID block, 64 bytes.
        b.buf.extend_from_slice(b"MDF     4.10    minibus ");
        b.buf.extend_from_slice(&[0; 4]);
        b.buf.extend_from_slice(&410u16.to_le_bytes());
        b.buf.resize(64, 0);

        let mut hd_data = Vec::with_capacity(32);
        hd_data.extend_from_slice(&start_wall_ns.to_le_bytes());
        hd_data.extend_from_slice(&[0; 4]); // tz, dst offsets
        hd_data.extend_from_slice(&[0, 0, 0, 0]); // time flags (UTC), class, flags, reserved
        hd_data.extend_from_slice(&[0; 16]); // start angle, distance
        let hd = b.block(b"HD", 6, &hd_data);

        let mut fh_data = Vec::with_capacity(16);
        fh_data.extend_from_slice(&start_wall_ns.to_le_bytes());
        fh_data.extend_from_slice(&[0; 8]);
        let fh = b.block(b"FH", 2, &fh_data);
        let fh_comment = b.tx("<FHcomment><TX>written by bench log</TX><tool_id>bench</tool_id><tool_vendor>minibus</tool_vendor><tool_version>0.1</tool_version></FHcomment>");
        b.link(fh, 1, fh_comment);
        b.link(hd, 1, fh);

        // Telemetry group.
        let tel_dg = b.block(b"DG", 4, &[0; 8]);
        b.link(hd, 0, tel_dg);
        let tel_cg = b.block(b"CG", 6, &cg_data(telemetry_record_bytes(), 0, 0));
        b.link(tel_dg, 1, tel_cg);
        let acq = b.tx("minibus/telemetry");
        b.link(tel_cg, 2, acq);
        let mut cns = vec![
            channel(
                &mut b,
                &Cn {
                    name: "t_s",
                    unit: "s",
                    comment: "simulated time",
                    cn_type: CN_MASTER,
                    sync: SYNC_TIME,
                    data_type: DT_FLOAT_LE,
                    byte_offset: 16,
                    bit_count: 64,
                },
            ),
            channel(
                &mut b,
                &Cn {
                    name: "seq",
                    unit: "",
                    comment: "sample sequence number (tick)",
                    cn_type: CN_FIXED,
                    sync: SYNC_NONE,
                    data_type: DT_UINT_LE,
                    byte_offset: 0,
                    bit_count: 64,
                },
            ),
            channel(
                &mut b,
                &Cn {
                    name: "wall_ns",
                    unit: "ns",
                    comment: "wall time, ns since the Unix epoch",
                    cn_type: CN_FIXED,
                    sync: SYNC_NONE,
                    data_type: DT_UINT_LE,
                    byte_offset: 8,
                    bit_count: 64,
                },
            ),
        ];
        for (i, sig) in SIGNALS.iter().enumerate() {
            cns.push(channel(
                &mut b,
                &Cn {
                    name: sig.name,
                    unit: sig.unit,
                    comment: sig.description,
                    cn_type: CN_FIXED,
                    sync: SYNC_NONE,
                    data_type: DT_FLOAT_LE,
                    byte_offset: 24 + 8 * i as u32,
                    bit_count: 64,
                },
            ));
        }
        let first = chain(&mut b, &cns);
        b.link(tel_cg, 1, first);

        // CAN bus-logging group.
        let can_dg = b.block(b"DG", 4, &[0; 8]);
        b.link(tel_dg, 0, can_dg);
        let can_cg = b.block(
            b"CG",
            6,
            &cg_data(
                CAN_RECORD_BYTES,
                CG_FLAG_BUS_EVENT | CG_FLAG_PLAIN_BUS_EVENT,
                u16::from(b'.'),
            ),
        );
        b.link(can_dg, 1, can_cg);
        let acq = b.tx("CAN_DataFrame");
        b.link(can_cg, 2, acq);
        let si = b.block(
            b"SI",
            3,
            &[SI_TYPE_BUS, SI_BUS_CAN, SI_FLAG_SIMULATED, 0, 0, 0, 0, 0],
        );
        let si_name = b.tx("CAN");
        b.link(si, 0, si_name);
        let si_path = b.tx("minibus bench");
        b.link(si, 1, si_path);
        b.link(can_cg, 3, si);
        let fixed = |name, offset, bits, data_type| Cn {
            name,
            unit: "",
            comment: "",
            cn_type: CN_FIXED,
            sync: SYNC_NONE,
            data_type,
            byte_offset: offset,
            bit_count: bits,
        };
        let ts = channel(
            &mut b,
            &Cn {
                name: "Timestamp",
                unit: "s",
                comment: "simulated time of the frame",
                cn_type: CN_MASTER,
                sync: SYNC_TIME,
                data_type: DT_FLOAT_LE,
                byte_offset: 0,
                bit_count: 64,
            },
        );
        let frame = channel(&mut b, &fixed("CAN_DataFrame", 8, 18 * 8, DT_BYTE_ARRAY));
        let parts = [
            channel(&mut b, &fixed("CAN_DataFrame.BusChannel", 8, 8, DT_UINT_LE)),
            channel(&mut b, &fixed("CAN_DataFrame.ID", 9, 29, DT_UINT_LE)),
            channel(&mut b, &fixed("CAN_DataFrame.IDE", 13, 1, DT_UINT_LE)),
            channel(&mut b, &fixed("CAN_DataFrame.DLC", 14, 4, DT_UINT_LE)),
            channel(
                &mut b,
                &fixed("CAN_DataFrame.DataLength", 15, 8, DT_UINT_LE),
            ),
            channel(
                &mut b,
                &fixed("CAN_DataFrame.DataBytes", 16, 64, DT_BYTE_ARRAY),
            ),
            channel(&mut b, &fixed("CAN_DataFrame.Dir", 24, 1, DT_UINT_LE)),
            channel(
                &mut b,
                &fixed("CAN_DataFrame.FaultInjected", 25, 1, DT_UINT_LE),
            ),
        ];
        let first_part = chain(&mut b, &parts);
        b.link(frame, 1, first_part);
        let first = chain(&mut b, &[ts, frame]);
        b.link(can_cg, 1, first);

        // The telemetry DT block, last: its records follow it in the file.
        let tel_dt = b.block(b"DT", 0, &[]);
        b.link(tel_dg, 2, tel_dt);
        out.write_all(&b.buf)?;
        Ok(Mdf4Writer {
            out,
            tel_cg,
            tel_dt,
            can_dg,
            can_cg,
            tel_count: 0,
            can_count: 0,
            can_records: Vec::new(),
            record: Vec::with_capacity(telemetry_record_bytes() as usize),
        })
    }

    /// Appends one telemetry record.
    pub fn write_telemetry(&mut self, s: &TelemetrySample) -> io::Result<()> {
        self.record.clear();
        self.record.extend_from_slice(&s.seq.to_le_bytes());
        self.record.extend_from_slice(&s.wall_ns.to_le_bytes());
        self.record.extend_from_slice(&s.t_s.to_le_bytes());
        for sig in SIGNALS {
            self.record.extend_from_slice(&(sig.get)(s).to_le_bytes());
        }
        self.out.write_all(&self.record)?;
        self.tel_count += 1;
        Ok(())
    }

    /// Appends one CAN frame (kept in memory until [`Mdf4Writer::finish`]).
    pub fn write_can(&mut self, c: &CanSample) {
        let r = &mut self.can_records;
        r.extend_from_slice(&(c.t_ns as f64 * 1e-9).to_le_bytes());
        r.push(c.port);
        r.extend_from_slice(&c.id.to_le_bytes());
        r.push(u8::from(c.flags & can_flags::EXTENDED != 0));
        r.push(c.len.min(8));
        r.push(c.len.min(8));
        r.extend_from_slice(&c.data);
        r.push(c.direction);
        r.push(c.fault_injected);
        self.can_count += 1;
    }

    /// Telemetry records written so far.
    pub fn telemetry_count(&self) -> u64 {
        self.tel_count
    }

    /// CAN records written so far.
    pub fn can_count(&self) -> u64 {
        self.can_count
    }

    /// Writes the CAN records, patches lengths and counts, flushes; returns the writer.
    pub fn finish(mut self) -> io::Result<W> {
        let end = self.out.stream_position()?;
        let pad = (8 - end % 8) % 8;
        self.out.write_all(&vec![0; pad as usize])?;
        let can_dt = end + pad;
        let can_len = 24 + self.can_records.len() as u64;
        self.out.write_all(b"##DT\0\0\0\0")?;
        self.out.write_all(&can_len.to_le_bytes())?;
        self.out.write_all(&0u64.to_le_bytes())?;
        self.out.write_all(&self.can_records)?;
        let tel_len = 24 + self.tel_count * u64::from(telemetry_record_bytes());
        for (at, value) in [
            (self.tel_dt + 8, tel_len),
            (self.tel_cg + CG_CYCLE_COUNT_AT, self.tel_count),
            (self.can_dg + 24 + 2 * 8, can_dt),
            (self.can_cg + CG_CYCLE_COUNT_AT, self.can_count),
        ] {
            self.out.seek(SeekFrom::Start(at))?;
            self.out.write_all(&value.to_le_bytes())?;
        }
        self.out.seek(SeekFrom::End(0))?;
        self.out.flush()?;
        Ok(self.out)
    }
}
