//! The SDO server of a simulated node (CiA 301, 7.2.4): expedited transfers, and
//! segmented ones for what does not fit in 4 bytes (the device name 0x1008, the
//! software version 0x100A, the drive's test string 0x2001). One transfer at a time, as
//! CiA 301's default SDO channel has it: a new initiate ends the one in progress, an
//! abort from the client ends it without an answer, a segment with the toggle bit not
//! alternated is aborted with 0x05030000, a segment outside a transfer with 0x05040001.

use sea_canopen::od::Address;
use sea_canopen::sdo::{AbortCode, Request, Response, SEGMENT_BYTES, Segment, Value};

use crate::dictionary::{Dictionary, MAX_TEXT};

/// The transfer in progress.
#[derive(Debug, Clone)]
enum Transfer {
    /// A segmented upload: the object's bytes, how many were sent, the toggle due.
    Upload {
        addr: Address,
        data: Vec<u8>,
        sent: usize,
        toggle: bool,
    },
    /// A segmented download: the size announced, the bytes so far, the toggle due.
    Download {
        addr: Address,
        size: Option<u32>,
        data: Vec<u8>,
        toggle: bool,
    },
}

/// What a request did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Served {
    /// The response.
    pub response: Response,
    /// The object whose value a completed download changed (for the device's side
    /// effects: a new heartbeat period, a consumer heartbeat restarted).
    pub written: Option<Address>,
}

impl Served {
    /// The abort code, when the response is an abort.
    pub fn abort(&self) -> Option<AbortCode> {
        match self.response {
            Response::Abort(_, code) => Some(code),
            _ => None,
        }
    }
}

/// The server's state: the transfer in progress, if any.
#[derive(Debug, Clone, Default)]
pub struct SdoServer {
    transfer: Option<Transfer>,
}

/// The address of an abort outside any transfer.
const NONE: Address = Address { index: 0, sub: 0 };

impl SdoServer {
    /// Serves one request over `od`: a number written is checked by the dictionary
    /// ([`Dictionary::check_write`], [`Dictionary::check_rules`]), handed to `apply`
    /// (the device's own checks and side effects), then stored; a string is stored by
    /// [`Dictionary::write_text`]. `size_indicated`: the expedited download's `s` bit.
    /// `None`: no answer is due (the client aborted).
    pub fn serve(
        &mut self,
        od: &mut Dictionary,
        req: Request,
        size_indicated: bool,
        apply: &mut dyn FnMut(&mut Dictionary, Address, i64) -> Result<(), AbortCode>,
    ) -> Option<Served> {
        let answer = |response| {
            Some(Served {
                response,
                written: None,
            })
        };
        let result = |a: Address, r: Result<(), AbortCode>, ok: Response| {
            Some(match r {
                Ok(()) => Served {
                    response: ok,
                    written: Some(a),
                },
                Err(code) => Served {
                    response: Response::Abort(a, code),
                    written: None,
                },
            })
        };
        match req {
            Request::Upload(a) => {
                self.transfer = None;
                match od.read_bytes(a) {
                    Err(code) => answer(Response::Abort(a, code)),
                    Ok(data) => match Value::from_bytes(&data) {
                        Some(v) => answer(Response::Uploaded(a, v)),
                        None => {
                            let size = data.len() as u32;
                            self.transfer = Some(Transfer::Upload {
                                addr: a,
                                data,
                                sent: 0,
                                toggle: false,
                            });
                            answer(Response::UploadInitiate(a, Some(size)))
                        }
                    },
                }
            }
            Request::UploadSegment { toggle } => match self.transfer.take() {
                Some(Transfer::Upload {
                    addr,
                    data,
                    sent,
                    toggle: due,
                }) => {
                    if toggle != due {
                        return answer(Response::Abort(addr, AbortCode::TOGGLE));
                    }
                    let end = (sent + SEGMENT_BYTES).min(data.len());
                    let last = end == data.len();
                    let seg = Segment::new(toggle, &data[sent..end], last).expect("7 bytes");
                    if !last {
                        self.transfer = Some(Transfer::Upload {
                            addr,
                            data,
                            sent: end,
                            toggle: !toggle,
                        });
                    }
                    answer(Response::UploadSegment(seg))
                }
                other => {
                    let addr = addr_of(other.as_ref());
                    answer(Response::Abort(addr, AbortCode::COMMAND_SPECIFIER))
                }
            },
            Request::Download(a, v) => {
                self.transfer = None;
                let r = write(od, a, v.bytes(), size_indicated, apply);
                result(a, r, Response::Downloaded(a))
            }
            Request::DownloadInitiate(a, size) => {
                self.transfer = None;
                let limit = match od.is_text(a) {
                    Ok(true) => MAX_TEXT,
                    Ok(false) => 4,
                    Err(code) => return answer(Response::Abort(a, code)),
                };
                if let Err(code) = od.check_writable(a) {
                    return answer(Response::Abort(a, code));
                }
                if size.is_some_and(|n| n as usize > limit) {
                    return answer(Response::Abort(a, AbortCode::LENGTH_TOO_HIGH));
                }
                self.transfer = Some(Transfer::Download {
                    addr: a,
                    size,
                    data: Vec::new(),
                    toggle: false,
                });
                answer(Response::Downloaded(a))
            }
            Request::DownloadSegment(seg) => match self.transfer.take() {
                Some(Transfer::Download {
                    addr,
                    size,
                    mut data,
                    toggle,
                }) => {
                    if seg.toggle != toggle {
                        return answer(Response::Abort(addr, AbortCode::TOGGLE));
                    }
                    data.extend_from_slice(seg.data());
                    if data.len() > MAX_TEXT {
                        return answer(Response::Abort(addr, AbortCode::LENGTH_TOO_HIGH));
                    }
                    let ack = Response::DownloadSegmentAck { toggle };
                    if !seg.last {
                        self.transfer = Some(Transfer::Download {
                            addr,
                            size,
                            data,
                            toggle: !toggle,
                        });
                        return answer(ack);
                    }
                    if size.is_some_and(|n| n as usize != data.len()) {
                        return answer(Response::Abort(addr, AbortCode::LENGTH_MISMATCH));
                    }
                    let r = write(od, addr, &data, true, apply);
                    result(addr, r, ack)
                }
                other => {
                    let addr = addr_of(other.as_ref());
                    answer(Response::Abort(addr, AbortCode::COMMAND_SPECIFIER))
                }
            },
            Request::Unsupported(a) => {
                self.transfer = None;
                answer(Response::Abort(a, AbortCode::COMMAND_SPECIFIER))
            }
            Request::Abort(..) => {
                self.transfer = None;
                None
            }
        }
    }

    /// Whether a segmented transfer is in progress.
    pub fn in_transfer(&self) -> bool {
        self.transfer.is_some()
    }
}

fn addr_of(t: Option<&Transfer>) -> Address {
    match t {
        Some(Transfer::Upload { addr, .. } | Transfer::Download { addr, .. }) => *addr,
        None => NONE,
    }
}

/// Writes `bytes` to `a`: a string as it is, a number through the dictionary's checks,
/// `apply`, then the store.
fn write(
    od: &mut Dictionary,
    a: Address,
    bytes: &[u8],
    size_indicated: bool,
    apply: &mut dyn FnMut(&mut Dictionary, Address, i64) -> Result<(), AbortCode>,
) -> Result<(), AbortCode> {
    if od.is_text(a)? {
        return od.write_text(a, bytes);
    }
    let v = Value::from_bytes(bytes).ok_or(AbortCode::LENGTH_MISMATCH)?;
    // Expedited with the size indicated (bit 0), as every client this rig meets sends
    // it; without it, 4 bytes arrive and the low ones count.
    let value = od
        .check_write(a, &v, size_indicated)
        .and_then(|value| od.check_rules(a, value).map(|()| value))?;
    apply(od, a, value)?;
    od.store(a, value);
    Ok(())
}
