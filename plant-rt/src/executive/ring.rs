//! Lock-free single-producer single-consumer rings between the tick and the I/O threads.

/// Creates a preallocated SPSC ring of `capacity` slots (at least 1) and returns its two ends.
///
/// One end lives in the tick (in the world), the other in an I/O thread. Pushing and popping never
/// allocate, lock or block: a full ring refuses the value, an empty ring returns `None`.
pub fn spsc_ring<T: Send>(capacity: usize) -> (RingSender<T>, RingReceiver<T>) {
    let (tx, rx) = rtrb::RingBuffer::new(capacity.max(1));
    (
        RingSender {
            inner: tx,
            dropped: 0,
        },
        RingReceiver { inner: rx },
    )
}

/// The producing end of an [`spsc_ring`].
#[derive(Debug)]
pub struct RingSender<T> {
    inner: rtrb::Producer<T>,
    dropped: u64,
}

impl<T> RingSender<T> {
    /// Pushes `value`; when the ring is full, gives it back as `Err(value)`.
    #[inline]
    pub fn push(&mut self, value: T) -> Result<(), T> {
        self.inner.push(value).map_err(|rtrb::PushError::Full(v)| v)
    }

    /// Pushes `value`, or drops it and counts the drop when the ring is full (what the tick does
    /// with a slow consumer: it never waits). Returns whether the value was queued.
    #[inline]
    pub fn push_or_drop(&mut self, value: T) -> bool {
        match self.inner.push(value) {
            Ok(()) => true,
            Err(_) => {
                self.dropped += 1;
                false
            }
        }
    }

    /// Pushes `value`, waiting (sleeping 50 us at a time) while the ring is full and the
    /// consumer lives; drops and counts it when the consumer is gone. For lockstep runs, which
    /// go at the consumer's pace and lose nothing: never in a real-time tick, which must not
    /// wait. Returns whether the value was queued.
    pub fn push_or_wait(&mut self, value: T) -> bool {
        let mut value = value;
        loop {
            match self.inner.push(value) {
                Ok(()) => return true,
                Err(rtrb::PushError::Full(back)) if self.inner.is_abandoned() => {
                    return self.push_or_drop(back);
                }
                Err(rtrb::PushError::Full(back)) => {
                    value = back;
                    std::thread::sleep(std::time::Duration::from_micros(50));
                }
            }
        }
    }

    /// Asks the CPU to bring the slot the next push writes into the cache (a prefetch of each
    /// of its cache lines; nothing is read or written). Called early in a tick, it hides the
    /// slot's cache misses behind the tick's work: after the tick thread slept, the ring's
    /// slots are cold. A no-op where there is no prefetch instruction, or when the ring is full.
    #[inline]
    pub fn prefetch_next(&mut self) {
        #[cfg(target_arch = "x86_64")]
        if let Ok(mut chunk) = self.inner.write_chunk_uninit(1) {
            let (slot, _) = chunk.as_mut_slices();
            let start = slot.as_ptr().cast::<i8>();
            let mut offset = 0;
            while offset < std::mem::size_of::<T>() {
                // SAFETY: a prefetch is only a hint: it neither reads nor writes memory as far
                // as the program is concerned, and the address lies within the slot.
                unsafe {
                    core::arch::x86_64::_mm_prefetch::<{ core::arch::x86_64::_MM_HINT_T0 }>(
                        start.add(offset),
                    )
                };
                offset += 64;
            }
            // The chunk is dropped uncommitted: nothing was pushed.
        }
    }

    /// How many values [`RingSender::push_or_drop`] dropped because the ring was full.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Free slots now.
    pub fn free_slots(&self) -> usize {
        self.inner.slots()
    }

    /// The ring's capacity.
    pub fn capacity(&self) -> usize {
        self.inner.buffer().capacity()
    }

    /// Whether the receiving end has been dropped.
    pub fn is_abandoned(&self) -> bool {
        self.inner.is_abandoned()
    }
}

/// The consuming end of an [`spsc_ring`].
#[derive(Debug)]
pub struct RingReceiver<T> {
    inner: rtrb::Consumer<T>,
}

impl<T> RingReceiver<T> {
    /// Takes the oldest value, or `None` when the ring is empty.
    #[inline]
    pub fn pop(&mut self) -> Option<T> {
        self.inner.pop().ok()
    }

    /// Takes at most `max` values, oldest first, handing each to `f`; returns how many it took.
    #[inline]
    pub fn drain_into(&mut self, max: usize, mut f: impl FnMut(T)) -> usize {
        let mut n = 0;
        while n < max {
            match self.inner.pop() {
                Ok(v) => {
                    f(v);
                    n += 1;
                }
                Err(_) => break,
            }
        }
        n
    }

    /// Values waiting now.
    pub fn len(&self) -> usize {
        self.inner.slots()
    }

    /// Whether no value is waiting.
    pub fn is_empty(&self) -> bool {
        self.inner.is_empty()
    }

    /// Whether the sending end has been dropped.
    pub fn is_abandoned(&self) -> bool {
        self.inner.is_abandoned()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ring_is_fifo_and_refuses_when_full() {
        let (mut tx, mut rx) = spsc_ring::<u32>(2);
        assert_eq!(tx.capacity(), 2);
        assert!(tx.push(1).is_ok());
        assert!(tx.push_or_drop(2));
        assert_eq!(tx.push(3), Err(3));
        assert!(!tx.push_or_drop(4));
        assert_eq!(tx.dropped(), 1);
        assert_eq!(rx.len(), 2);
        assert_eq!(rx.pop(), Some(1));
        let mut got = Vec::new();
        assert_eq!(rx.drain_into(10, |v| got.push(v)), 1);
        assert_eq!(got, vec![2]);
        assert!(rx.is_empty());
        drop(tx);
        assert!(rx.is_abandoned());
    }

    #[test]
    fn prefetch_pushes_nothing_and_push_or_wait_waits_for_room() {
        let (mut tx, mut rx) = spsc_ring::<[u64; 40]>(2);
        tx.prefetch_next();
        assert!(rx.is_empty(), "a prefetch queues nothing");
        assert!(tx.push([1; 40]).is_ok());
        assert!(tx.push([2; 40]).is_ok());
        // Full: a no-op.
        tx.prefetch_next();
        let consumer = std::thread::spawn(move || {
            std::thread::sleep(std::time::Duration::from_millis(20));
            let mut got = Vec::new();
            while got.len() < 3 {
                if let Some(v) = rx.pop() {
                    got.push(v[0]);
                }
            }
            got
        });
        // Waits until the consumer made room.
        assert!(tx.push_or_wait([3; 40]));
        assert_eq!(consumer.join().unwrap(), vec![1, 2, 3]);
        // The consumer is gone: dropped and counted instead of waiting for ever.
        assert!(tx.push([4; 40]).is_ok());
        assert!(tx.push([5; 40]).is_ok());
        assert!(!tx.push_or_wait([6; 40]));
        assert_eq!(tx.dropped(), 1);
    }
}
