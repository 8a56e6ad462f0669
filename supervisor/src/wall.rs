//! Wall time, for records and for the operator: now, and a time as a person reads it.

/// Now, s since the Unix epoch.
pub fn now_unix_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// `12:03:11` today, `2026-12-16 12:03:11` on another day (local time).
pub fn local_time(unix_s: i64) -> String {
    let broken_down = |t: i64| {
        // SAFETY: localtime_r writes only into the tm it is given.
        unsafe {
            let mut tm: libc::tm = std::mem::zeroed();
            let t = t as libc::time_t;
            libc::localtime_r(&t, &mut tm);
            tm
        }
    };
    let tm = broken_down(unix_s);
    let today = broken_down(now_unix_s() as i64);
    let time = format!("{:02}:{:02}:{:02}", tm.tm_hour, tm.tm_min, tm.tm_sec);
    if (tm.tm_year, tm.tm_yday) == (today.tm_year, today.tm_yday) {
        time
    } else {
        format!("{}-{:02}-{:02} {time}", tm.tm_year + 1900, tm.tm_mon + 1, tm.tm_mday)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_of_today_are_clock_times_and_older_ones_carry_their_date() {
        let now = now_unix_s() as i64;
        assert_eq!(local_time(now).len(), "12:03:11".len());
        assert_eq!(local_time(now - 3 * 86_400).len(), "2026-12-16 12:03:11".len());
    }
}
