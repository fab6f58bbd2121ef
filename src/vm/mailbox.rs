//! Command.mod's message queues: the 20 mailboxes (`c_cmd.h` MESSAGE_QUEUE, 5 messages each)
//! and the datalog buffer (DATALOG_QUEUE, 30), as `c_cmd.c` keeps them.
//!
//! A queue is a ring of dope-vector indices with a read and a write index; each message is a
//! byte array (element size 1) in the program's memory pool, so a program that has received
//! messages has the pool layout a brick would have (OffsetDVA, the dope-vector count, where
//! later arrays land):
//! - `cCmdMessageWrite` / `cCmdDatalogWrite`: when the write slot still holds a message the
//!   queue is full; the read index moves on (the oldest is dropped) and the slot's dope vector
//!   is reused, sized to the new message by `cCmdDVArrayAlloc` (shrunk or grown in place, or
//!   moved to the pool's end). Otherwise a new dope vector comes off the free list
//!   (`cCmdAllocDopeVector(.., 1)`). When the array cannot be had, the dope vector is freed and
//!   the slot emptied. Then the bytes are copied and the write index moves on.
//! - `cCmdMessageRead` with Remove frees the read slot's dope vector (`cCmdFreeDopeVector`)
//!   and moves the read index on; without it the message stays.
//! - `cCmdMessageGetSize`: the read slot's Count; an empty slot is STAT_MSG_EMPTY_MAILBOX.
//!   A message of 0 bytes (a program can write an empty byte array) has size 0: the readers
//!   treat it as no message and leave it where it is (`cCmdWrapMessageRead`, RC_MESSAGE_READ).
//!
//! `cCmdActivateProgram` empties every queue (all slots NOT_A_DS_ID, both indices 0): a new
//! [`MsgQueue`] is that.

use super::dataspace::Dataspace;
use super::rxe::NOT_A_DS_ID;
use super::Fault;

/// `c_cmd.h` MESSAGE_QUEUE_COUNT.
pub const MAILBOXES: usize = 20;
/// `c_cmd.h` MESSAGES_PER_QUEUE: a new message into a full mailbox drops the oldest.
pub const MESSAGES_PER_MAILBOX: usize = 5;
/// `c_cmd.h` DATALOG_QUEUE_DEPTH.
pub const DATALOG_QUEUE_DEPTH: usize = 30;

/// One queue: `N` slots of dope-vector indices, the read and write indices.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MsgQueue<const N: usize> {
    read: usize,
    write: usize,
    messages: [u16; N],
}

impl<const N: usize> Default for MsgQueue<N> {
    fn default() -> Self {
        MsgQueue {
            read: 0,
            write: 0,
            messages: [NOT_A_DS_ID; N],
        }
    }
}

impl<const N: usize> MsgQueue<N> {
    /// Stores `data` as the newest message (after the caller's checks of the queue id, the
    /// program and the size). Ok(true) when the queue was full and the oldest was dropped.
    pub fn write(&mut self, ds: &mut Dataspace, data: &[u8]) -> Result<bool, Fault> {
        let slot = self.messages[self.write];
        let full = slot != NOT_A_DS_ID;
        let dv = if full {
            self.read = (self.read + 1) % N;
            slot
        } else {
            let dv = ds.alloc_dv(1)?;
            self.messages[self.write] = dv;
            dv
        };
        if let Err(f) = ds.set_dv_bytes(dv, data) {
            // The firmware frees the dope vector and empties the slot.
            let _ = ds.free_dv(dv, None);
            self.messages[self.write] = NOT_A_DS_ID;
            return Err(f);
        }
        self.write = (self.write + 1) % N;
        Ok(full)
    }

    /// The oldest message's size (`cCmdMessageGetSize`), None when the queue is empty.
    pub fn size(&self, ds: &Dataspace) -> Option<u16> {
        let dv = self.messages[self.read];
        (dv != NOT_A_DS_ID).then(|| ds.dv(dv).map_or(0, |d| d.count))
    }

    /// The oldest message (`cCmdMessageRead`), freed from the pool when `remove`; None when the
    /// queue is empty.
    pub fn read(&mut self, ds: &mut Dataspace, remove: bool) -> Result<Option<Vec<u8>>, Fault> {
        let dv = self.messages[self.read];
        if dv == NOT_A_DS_ID {
            return Ok(None);
        }
        let bytes = ds.dv(dv)?.data.clone();
        if remove {
            ds.free_dv(dv, None)?;
            self.messages[self.read] = NOT_A_DS_ID;
            self.read = (self.read + 1) % N;
        }
        Ok(Some(bytes))
    }

    /// The messages waiting, oldest first.
    pub fn messages(&self, ds: &Dataspace) -> Vec<Vec<u8>> {
        (0..N)
            .map(|i| self.messages[(self.read + i) % N])
            .take_while(|&dv| dv != NOT_A_DS_ID)
            .filter_map(|dv| ds.dv(dv).ok().map(|d| d.data.clone()))
            .collect()
    }
}

/// `c_cmd.iom` STAT_MSG_EMPTY_MAILBOX, STAT_MSG_BUFFERWRAP, ERR_INVALID_QUEUE and
/// ERR_INVALID_SIZE.
pub(super) const STAT_MSG_EMPTY_MAILBOX: i8 = 64;
pub(super) const STAT_MSG_BUFFERWRAP: i8 = 16;
pub(super) const ERR_INVALID_QUEUE: i8 = -18;
pub(super) const ERR_INVALID_SIZE: i8 = -19;
/// `c_cmd.h` MAX_MESSAGE_SIZE and MAX_DATALOG_SIZE, with the NUL.
pub(super) const MAX_MESSAGE_SIZE: usize = 59;
pub(super) const MAX_DATALOG_SIZE: usize = 60;

impl super::Interpreter {
    /// `cCmdMessageWrite` into mailbox `queue` of the running program: its status (NO_ERR,
    /// ERR_INVALID_QUEUE, ERR_INVALID_SIZE); Err when the pool has no room (ERR_MEM, after the
    /// compaction the firmware tries).
    pub fn message_write(&mut self, queue: usize, data: &[u8]) -> Result<i8, Fault> {
        let Some(q) = self.messages.get_mut(queue) else {
            return Ok(ERR_INVALID_QUEUE);
        };
        if data.len() > MAX_MESSAGE_SIZE {
            return Ok(ERR_INVALID_SIZE);
        }
        q.write(&mut self.ds, data)?;
        Ok(0)
    }

    /// `cCmdMessageGetSize`, then `cCmdMessageRead` of mailbox `queue` when it holds a message
    /// of at least one byte (RC_MESSAGE_READ's order): the status and the message (empty when
    /// none was read). A message of 0 bytes stays in the queue with status NO_ERR.
    pub fn message_read(&mut self, queue: usize, remove: bool) -> Result<(i8, Vec<u8>), Fault> {
        let Some(q) = self.messages.get_mut(queue) else {
            return Ok((ERR_INVALID_QUEUE, Vec::new()));
        };
        match q.size(&self.ds) {
            None => Ok((STAT_MSG_EMPTY_MAILBOX, Vec::new())),
            Some(0) => Ok((0, Vec::new())),
            Some(_) => Ok((0, q.read(&mut self.ds, remove)?.unwrap_or_default())),
        }
    }

    /// The messages waiting in each mailbox that holds any, oldest first.
    pub fn mailboxes(&self) -> Vec<(usize, Vec<Vec<u8>>)> {
        self.messages
            .iter()
            .enumerate()
            .map(|(i, q)| (i, q.messages(&self.ds)))
            .filter(|(_, m)| !m.is_empty())
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vm::io::{HeadlessIo, HeadlessSettings};
    use crate::vm::iomap::command::MEMORY_POOL;
    use crate::vm::rxe::Program;
    use crate::vm::{Vm, VmSettings};
    use std::sync::Arc;

    /// tests/vm/echo.nxc, compiled by nbc.
    const ECHO_RXE: &[u8] = include_bytes!("../../tests/vm/fixtures/echo.rxe");

    /// Dope vector `i` as the pool holds it: Offset, ElemSize, Count, BackLink, Link.
    fn dv(vm: &mut Vm<HeadlessIo>, i: usize) -> [u16; 5] {
        let at = vm.ds.pool().offset_dva() - MEMORY_POOL + 10 * i;
        let img = vm.ds.pool_image();
        std::array::from_fn(|f| u16::from_le_bytes([img[at + 2 * f], img[at + 2 * f + 1]]))
    }

    #[test]
    fn a_direct_message_takes_a_dope_vector_off_the_free_list_and_a_read_frees_it() {
        let program = Arc::new(Program::load(ECHO_RXE).unwrap());
        let file_dvs = program.dope_vectors.len();
        let mut vm = Vm::new(
            program,
            HeadlessIo::new(HeadlessSettings::default()),
            VmSettings::default(),
        );
        // RC_MESSAGE_WRITE -> cCmdMessageWrite: cCmdAllocDopeVector(.., 1) takes FreeHead, the
        // first of the dope vectors cCmdGrowDopeVectorArray primed at activation; the message
        // is the telegram's bytes, its NUL too; the dope vector is the list's tail.
        assert_eq!(vm.message_write(2, b"hi\0").unwrap(), 0);
        let d = dv(&mut vm, file_dvs);
        assert_eq!((d[1], d[2], d[4]), (1, 3, NOT_A_DS_ID));
        let ds_at = vm.ds.pool().offset_ds() - MEMORY_POOL;
        let data = ds_at + usize::from(d[0]);
        assert_eq!(vm.ds.pool_image()[data..data + 3], *b"hi\0");
        // cCmdMessageRead without Remove leaves it; with Remove cCmdFreeDopeVector resets it.
        assert_eq!(vm.message_read(2, false).unwrap(), (0, b"hi\0".to_vec()));
        assert_eq!(dv(&mut vm, file_dvs)[2], 3);
        assert_eq!(vm.message_read(2, true).unwrap(), (0, b"hi\0".to_vec()));
        assert_eq!(dv(&mut vm, file_dvs)[..3], [0xFFFF, 0, 0]);
        assert_eq!(vm.message_read(2, true).unwrap().0, STAT_MSG_EMPTY_MAILBOX);
        // QueueID >= MESSAGE_QUEUE_COUNT; Length > MAX_MESSAGE_SIZE.
        assert_eq!(vm.message_write(20, b"x\0").unwrap(), ERR_INVALID_QUEUE);
        assert_eq!(vm.message_write(0, &[b'a'; 60]).unwrap(), ERR_INVALID_SIZE);
        assert!(vm.mailboxes().is_empty());
    }
}
