//! Many environments on a few threads (the actor's `actor.env_threads`, the Python `VecSim`'s
//! `threads`): each free thread takes the next item not yet done rather than a fixed share — a
//! step that picks and re-settles costs several times one that does not, so fixed shares would
//! leave a thread idle while another finishes its expensive environments.

/// Runs `f(i, &mut items[i])` for every item on up to `threads` threads, the caller's among them
/// (1: in turn on the caller's). Every item is run even when one fails; the error returned is the
/// caller's thread's first, else a helper's. A panic in `f` is raised again here.
pub fn for_each_on_threads<T, E, F>(items: &mut [T], threads: usize, f: F) -> Result<(), E>
where
    T: Send,
    E: Send,
    F: Fn(usize, &mut T) -> Result<(), E> + Sync,
{
    if threads <= 1 || items.len() <= 1 {
        let mut result = Ok(());
        for (i, item) in items.iter_mut().enumerate() {
            let r = f(i, item);
            result = result.and(r);
        }
        return result;
    }
    let workers = threads.min(items.len());
    let queue = std::sync::Mutex::new(items.iter_mut().enumerate());
    let work = || -> Result<(), E> {
        let mut result = Ok(());
        loop {
            // A poisoned lock means another worker panicked; its panic is raised again below.
            let next = match queue.lock() {
                Ok(mut q) => q.next(),
                Err(_) => return result,
            };
            match next {
                Some((i, item)) => {
                    let r = f(i, item);
                    result = result.and(r);
                }
                None => return result,
            }
        }
    };
    std::thread::scope(|scope| {
        let work = &work;
        let handles: Vec<_> = (1..workers).map(|_| scope.spawn(work)).collect();
        let mut result = work();
        for handle in handles {
            match handle.join() {
                Ok(r) => result = result.and(r),
                Err(panic) => std::panic::resume_unwind(panic),
            }
        }
        result
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};

    #[test]
    fn every_item_runs_once_on_any_number_of_threads_and_an_error_comes_back() {
        for threads in [1, 2, 3, 8] {
            let mut items = vec![0u32; 13];
            let calls = AtomicUsize::new(0);
            let result = for_each_on_threads(&mut items, threads, |i, item| {
                calls.fetch_add(1, Ordering::Relaxed);
                *item += i as u32 + 1;
                if i == 5 { Err(format!("item {i}")) } else { Ok(()) }
            });
            assert_eq!(result, Err("item 5".to_string()), "threads = {threads}");
            assert_eq!(calls.load(Ordering::Relaxed), 13, "threads = {threads}");
            assert!(items.iter().enumerate().all(|(i, v)| *v == i as u32 + 1));
        }
    }
}
