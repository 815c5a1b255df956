// Which virtual object each other user has in hand, read from the states: a scene moves it with
// that user's virtual hand (docs/unity.md, "The carried object"). This user's own is exact
// (BodyWarp.CarriedObject, from its plans); another user's plans are not sent here, and `state`
// says each user's phase and hands but not what it holds, so it is inferred.
using System.Collections.Generic;

namespace Pihr
{
    /// <summary>
    /// The objects other users carry, from the <c>state</c> messages. When a user's phase turns to
    /// holding (or straight to reset_place or carrying, a state in between missed), its object is
    /// the free one nearest its virtual hand on the table plane, within <see cref="Radius"/>: it
    /// grabs with its real hand on the prop and the offset object − prop, so its virtual hand is
    /// on the object (within the 2 cm grab radius). The object is kept until the phase leaves
    /// holding, reset_place and carrying (placed: the state then has it at its new place). A user
    /// first seen with its prop in hand (this client connected mid-move) is inferred the same way,
    /// so only if its hand is still by the object.
    /// </summary>
    public sealed class CarriedObjects
    {
        /// <summary>No object within this distance (m, x, y) of the hand at the grab: none inferred.</summary>
        public double Radius = 0.06;

        private readonly Dictionary<string, string> _held = new Dictionary<string, string>();
        private readonly Dictionary<string, string> _phases = new Dictionary<string, string>();

        /// <summary>The object <paramref name="user"/> carries (null: none, or not known).</summary>
        public string Of(string user)
        {
            string obj;
            return user != null && _held.TryGetValue(user, out obj) ? obj : null;
        }

        /// <summary>The user carrying <paramref name="obj"/> (null: nobody known).</summary>
        public string HolderOf(string obj)
        {
            foreach (var kv in _held)
                if (kv.Value == obj)
                    return kv.Key;
            return null;
        }

        /// <summary>Phases in which the user's prop is in its hand.</summary>
        public static bool InHand(string phase)
        {
            return phase == "holding" || phase == "reset_place" || phase == "carrying";
        }

        /// <summary>Forget everything (a new connection: its first state starts afresh).</summary>
        public void Clear()
        {
            _held.Clear();
            _phases.Clear();
        }

        /// <summary>Take in a state; <paramref name="me"/> (this client's user, whose own object the
        /// warp knows exactly) is skipped.</summary>
        public void ApplyState(StateMessage state, string me)
        {
            if (state == null)
                return;
            foreach (var kv in state.Users)
            {
                string user = kv.Key, phase = kv.Value.Phase, before;
                if (user == me)
                    continue;
                bool had = _phases.TryGetValue(user, out before);
                _phases[user] = phase;
                if (!InHand(phase))
                {
                    _held.Remove(user);
                    continue;
                }
                if (_held.ContainsKey(user) || (had && InHand(before)))
                    continue;  // carrying on (or the nearest at the grab was too far: unknown until placed)
                string obj = Nearest(state, kv.Value.HandVirtual, user);
                if (obj != null)
                    _held[user] = obj;
            }
            foreach (string gone in new List<string>(_held.Keys))
                if (!state.Users.ContainsKey(gone))
                    _held.Remove(gone);
        }

        private string Nearest(StateMessage state, Vec3? hand, string user)
        {
            if (!hand.HasValue)
                return null;
            string best = null;
            double bestDistance = Radius;
            foreach (var kv in state.Objects)
            {
                string holder = HolderOf(kv.Key);
                if (holder != null && holder != user)
                    continue;
                double d = Vec3.DistanceXY(kv.Value, hand.Value);
                if (d <= bestDistance)
                {
                    best = kv.Key;
                    bestDistance = d;
                }
            }
            return best;
        }
    }
}
